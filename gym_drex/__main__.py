import sys

from gym_drex.cli import main

sys.exit(main())
