"""Tests for gym_drex._format: space descriptions and all-or-nothing writes."""

import os
import stat

import pytest
from gymnasium import spaces

from gym_drex._format import atomic_dir, atomic_write, space_to_json, spaces_compatible


def test_atomic_write_leaves_the_old_file_when_the_block_fails(tmp_path):
    p = tmp_path / "card.json"
    p.write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_write(p, "w") as f:
        f.write("half")
        raise KeyboardInterrupt
    assert p.read_text() == "old" and sorted(x.name for x in tmp_path.iterdir()) == ["card.json"]


def test_atomic_write_gives_the_usual_mode(tmp_path):
    with atomic_write(tmp_path / "sub" / "x.bin") as f:  # makes the parent folder
        f.write(b"1")
    mode = stat.S_IMODE(os.stat(tmp_path / "sub" / "x.bin").st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask  # not mkstemp's 0600


def test_atomic_dir_refuses_then_replaces_only_when_complete(tmp_path):
    out = tmp_path / "model"
    out.mkdir()
    (out / "model.onnx").write_text("v1")
    with pytest.raises(FileExistsError, match="already exists; pass `force=True` to replace it"):
        with atomic_dir(out):
            pass
    with pytest.raises(RuntimeError), atomic_dir(out, force=True) as tmp:
        (tmp / "model.onnx").write_text("v2, half")
        raise RuntimeError("stopped")
    assert (out / "model.onnx").read_text() == "v1"
    with atomic_dir(out, force=True) as tmp:
        (tmp / "model.onnx").write_text("v2")
    assert (out / "model.onnx").read_text() == "v2"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["model"]  # no temporaries left


def test_spaces_compatible_ignores_dtypes_not_layout():
    box = space_to_json(spaces.Box(-1, 1, (3,)))
    assert spaces_compatible(box, space_to_json(spaces.Box(-1, 1, (3,), dtype="float64")))
    assert not spaces_compatible(box, space_to_json(spaces.Box(-1, 1, (4,))))
    d1 = space_to_json(spaces.Dict({"a": spaces.Box(0, 1, (2,)), "b": spaces.Discrete(3)}))
    d2 = space_to_json(spaces.Dict({"a": spaces.Box(0, 1, (2,)), "b": spaces.Discrete(4)}))
    assert spaces_compatible(d1, d1) and not spaces_compatible(d1, d2)


def test_space_to_json_refuses_what_a_reward_model_cannot_take():
    with pytest.raises(TypeError, match=r"`space` should be a Box, .* Received Text"):
        space_to_json(spaces.Text(5))
