"""Tests of gym_drex/store.py and the ``gym-drex models`` verb."""

from __future__ import annotations

import hashlib
import io
import json
import subprocess
import tarfile
import zipfile

import gymnasium as gym
import numpy as np
import pytest

from gym_drex import store
from gym_drex._format import sha256_file
from gym_drex.cli import main
from gym_drex.testing import make_linear_model, write_model_folder

ID = "DREX-TestStore-v0"


@pytest.fixture
def src(tmp_path):
    """A model folder outside the store, with a small extra file."""
    folder = write_model_folder(tmp_path / "src" / "cheetah", model_id=ID)
    (folder / "README.txt").write_text("rebuild: gym-drex fit ...")
    return folder


def _zip(folder, path, prefix="cheetah/"):
    with zipfile.ZipFile(path, "w") as zf:
        for f in folder.iterdir():
            zf.write(f, prefix + f.name)
    return path


def _tar(folder, path, prefix="cheetah/"):
    with tarfile.open(path, "w:gz") as tf:
        for f in folder.iterdir():
            tf.add(f, prefix + f.name)
    return path


def test_dirs(monkeypatch, tmp_path):
    monkeypatch.setenv("GYM_DREX_HOME", str(tmp_path / "h"))
    assert store.user_models_dir() == tmp_path / "h" / "models"
    monkeypatch.delenv("GYM_DREX_HOME")
    assert "gym-drex" in str(store.home_dir())
    assert store.bundled_models_dir().name == "models"
    with pytest.raises(ValueError, match=r"`source` should be 'bundled', 'user' or None"):
        store.find_models("mine")


@pytest.mark.parametrize("kind", ["folder", "zip", "tar.gz", "flat-zip"])
def test_install_kinds(model_store, src, tmp_path, kind):
    source = {
        "folder": lambda: src,
        "zip": lambda: _zip(src, tmp_path / "m.zip"),
        "tar.gz": lambda: _tar(src, tmp_path / "m.tar.gz"),
        "flat-zip": lambda: _zip(src, tmp_path / "flat.zip", prefix=""),
    }[kind]()
    entry = store.install(source)
    model_store.registered.append(ID)
    assert (entry.id, entry.env_id, entry.source) == (ID, "HalfCheetah-v5", "user")
    assert entry.path == model_store.models_dir / ID
    assert sorted(p.name for p in entry.path.iterdir()) == ["README.txt", "card.json", "model.onnx"]
    assert entry.correlation == 0.8 and entry.size > 0
    assert gym.spec(ID).kwargs["reward_model"] == str(entry.path)  # registered right away
    assert [e.id for e in store.find_models("user")] == [ID]
    assert store.get_model(ID).path == entry.path


def test_install_bare_onnx(model_store, tmp_path):
    onnx = make_linear_model(tmp_path / "r.onnx", env_id=None, obs_dim=17)
    with pytest.raises(ValueError, match=r"`env_id` should name the env of .*r\.onnx'"):
        store.install(onnx)
    entry = store.install(onnx, env_id="HalfCheetah-v5")
    model_store.registered.append(entry.id)
    assert entry.card["max_episode_steps"] == 1000  # the base env's registered limit
    with pytest.raises(ValueError, match=r"`env_id` 'HalfCheetahh-v5' \(given, or read from"):
        store.install(onnx, env_id="HalfCheetahh-v5")
    with pytest.raises(ValueError, match=r"`model_id` should look like"):
        store.install(onnx, env_id="HalfCheetah-v5", model_id="bad id")
    assert entry.id == "DREX-Model-v0"  # from the file's metadata
    assert entry.card["sha256"] == sha256_file(entry.model_path)
    other = store.install(onnx, env_id="HalfCheetah-v5", model_id="DREX-TestBare-v2")
    model_store.registered.append(other.id)
    assert gym.make(other.id).spec.id == "DREX-TestBare-v2"


@pytest.mark.parametrize("kind", ["folder", "zip", "flat-zip"])
def test_install_under_another_id(model_store, src, tmp_path, kind):
    """``--id`` renames a folder or archive on install; the source's card is untouched."""
    before = (src / "card.json").read_bytes()
    source = {
        "folder": lambda: src,
        "zip": lambda: _zip(src, tmp_path / "m.zip"),
        "flat-zip": lambda: _zip(src, tmp_path / "flat.zip", prefix=""),
    }[kind]()
    entry = store.install(source, model_id="DREX-TestRenamed-v1")
    model_store.registered.append(entry.id)
    assert entry.id == "DREX-TestRenamed-v1" and entry.path.name == "DREX-TestRenamed-v1"
    assert json.loads((entry.path / "card.json").read_text())["id"] == "DREX-TestRenamed-v1"
    assert (src / "card.json").read_bytes() == before
    assert [e.id for e in store.find_models("user")] == ["DREX-TestRenamed-v1"]
    assert gym.make("DREX-TestRenamed-v1").spec.id == "DREX-TestRenamed-v1"
    with pytest.raises(ValueError, match=r"`model_id` should look like .* Received 'not-an-id'"):
        store.install(src, model_id="not-an-id")
    with pytest.raises(ValueError, match=r"`env_id` names the env of a bare .onnx"):
        store.install(src, env_id="Hopper-v5")


def test_install_refuses_clash_unless_forced(model_store, src):
    store.install(src)
    model_store.registered.append(ID)
    with pytest.raises(FileExistsError, match=r"`DREX-TestStore-v0` is already installed.*"
                                              r"pass `force=True` to replace it"):
        store.install(src)
    assert store.install(src, force=True).id == ID


def test_install_refuses_foreign_id(model_store, tmp_path):
    folder = write_model_folder(tmp_path / "x", model_id="Hopper-v5", env_id="Hopper-v5",
                                obs_dim=11)
    with pytest.raises(FileExistsError, match=r"registered by another package"):
        store.install(folder)
    assert store.find_models("user") == []


def _run_python(python, model_store, code: str) -> str:
    """Run ``code`` in a fresh interpreter that sees the test's store; its stdout."""
    out = subprocess.run([python, "-c", code], env=model_store.env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout


def _edit_card(folder, **changes):
    card = json.loads((folder / "card.json").read_text())
    card.update(changes)
    (folder / "card.json").write_text(json.dumps(card))


@pytest.mark.parametrize(
    "changes, error, match",
    [
        ({"sha256": "f" * 64}, ValueError, r"`sha256` in .* should match model\.onnx"),
        ({"sha256": None}, ValueError, r"`sha256` in card\.json .* 64-hex-digit"),
        ({"env_id": "Hopper-v5"}, ValueError, r"expects observations .*'Hopper-v5'"),
        ({"env_id": "NoSuchEnv-v0"}, ValueError, r"`env_id` 'NoSuchEnv-v0' .* cannot be made"),
        ({"id": "DREX-NoVersion"}, ValueError, r"should look like 'DREX-<Env>-v<k>'"),
        ({"id": 5}, ValueError, r"card\.json of `source` .* non-empty string `id`. Received 5"),
        ({"id": "DREX:Evil-v0"}, ValueError, r"letters, digits, .* Received 'DREX:Evil-v0'"),
        ({"id": "My Hopper-v0"}, ValueError, r"should look like .* Received 'My Hopper-v0'"),
        ({"max_episode_steps": 0}, ValueError, r"`max_episode_steps` should be a positive"),
    ],
)
def test_install_verifies_before_copying(model_store, src, changes, error, match):
    _edit_card(src, **changes)
    with pytest.raises(error, match=match):
        store.install(src)
    assert not any(model_store.models_dir.iterdir())  # nothing half-installed


def test_a_bad_card_in_the_store_is_skipped_not_fatal(model_store, python):
    """One folder with an id Gymnasium cannot register must not break the import."""
    model_store.add("good", model_id="DREX-TestGood-v0")
    model_store.add("bad", model_id="DREX-TestGood-v0")
    _edit_card(model_store.models_dir / "bad", id="My Hopper")
    with pytest.warns(UserWarning, match=r"Skipping model folder .*bad.* Received 'My Hopper'"):
        assert [e.id for e in store.find_models("user")] == ["DREX-TestGood-v0"]
    out = _run_python(python, model_store, "import warnings; warnings.simplefilter('ignore'); "
                      "import gymnasium as gym, gym_drex; "
                      "print(gym.make('DREX-TestGood-v0').spec.id)")
    assert out.strip().splitlines()[-1] == "DREX-TestGood-v0"


def test_install_copies_what_a_link_names(model_store, src, tmp_path):
    """A symlinked model.onnx or card.json is installed as the file it names."""
    linked = tmp_path / "linked"
    linked.mkdir()
    (linked / "model.onnx").symlink_to(src / "model.onnx")
    (linked / "card.json").symlink_to(src / "card.json")
    entry = store.install(linked)
    model_store.registered.append(entry.id)
    assert sorted(p.name for p in entry.path.iterdir()) == ["card.json", "model.onnx"]
    assert not any(p.is_symlink() for p in entry.path.iterdir())
    assert (entry.path / "model.onnx").read_bytes() == (src / "model.onnx").read_bytes()


@pytest.mark.parametrize("name", ["m.zip", "m.tar.gz"])
def test_install_names_a_corrupt_archive(model_store, tmp_path, name):
    bad = tmp_path / name
    bad.write_bytes(b"garbage\n")
    kind = "zip" if name.endswith(".zip") else "tar"
    with pytest.raises(ValueError, match=rf"`source` .*{name}' should be a readable {kind}"):
        store.install(bad)
    assert not any(model_store.models_dir.iterdir())


def test_arguments_of_the_wrong_type_are_named(model_store):
    with pytest.raises(TypeError, match=r"`model_id` should be a str. Received NoneType"):
        store.get_model(None)
    with pytest.raises(TypeError, match=r"`source` should be a path .* Received int"):
        store.install(3)


def test_install_rejects_missing_parts(model_store, tmp_path, src):
    with pytest.raises(FileNotFoundError, match=r"does not exist"):
        store.install(tmp_path / "nope")
    (src / "card.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"should hold card\.json next to model\.onnx"):
        store.install(src)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match=r"should hold model\.onnx and card\.json"):
        store.install(empty)
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match=r"should be a model folder, a \.zip, \.tar\.gz or"):
        store.install(tmp_path / "notes.txt")


@pytest.mark.parametrize("name", ["/etc/evil", "../evil", "cheetah/../../evil"])
def test_archive_path_traversal_rejected(model_store, tmp_path, name):
    bad_zip = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad_zip, "w") as zf:
        zf.writestr(name, "x")
    with pytest.raises(ValueError, match=r"(absolute|'\.\.')"):
        store.install(bad_zip)
    bad_tar = tmp_path / "bad.tar.gz"
    with tarfile.open(bad_tar, "w:gz") as tf:
        info = tarfile.TarInfo(name)
        info.size = 1
        tf.addfile(info, io.BytesIO(b"x"))
    with pytest.raises(ValueError, match=r"(absolute|'\.\.')"):
        store.install(bad_tar)
    assert not (tmp_path / "evil").exists() and not any(model_store.models_dir.iterdir())


def test_archive_links_rejected(model_store, tmp_path):
    bad = tmp_path / "link.tar.gz"
    with tarfile.open(bad, "w:gz") as tf:
        info = tarfile.TarInfo("cheetah/model.onnx")
        info.type = tarfile.SYMTYPE
        info.linkname = "/etc/passwd"
        tf.addfile(info)
    with pytest.raises(ValueError, match=r"should hold only files and folders.*link"):
        store.install(bad)


def test_remove(model_store, src, monkeypatch, tmp_path):
    store.install(src)
    model_store.registered.append(ID)
    assert store.remove(ID) == model_store.models_dir / ID
    assert ID not in gym.registry and not (model_store.models_dir / ID).exists()
    store.install(src)
    with pytest.raises(store.ModelNotFound, match=r"No model `DREX-TestStoree-v0`.*Did you"):
        store.remove("DREX-TestStoree-v0")
    bundled = tmp_path / "bundled"
    write_model_folder(bundled / "b", model_id="DREX-TestBundled-v0")
    monkeypatch.setattr(store, "bundled_models_dir", lambda: bundled)
    with pytest.raises(ValueError, match=r"is bundled with gym-drex.*only user models"):
        store.remove("DREX-TestBundled-v0")
    assert (bundled / "b").exists()


def test_cli(model_store, src, capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(store, "bundled_models_dir", lambda: tmp_path / "no-bundled-models")
    assert main(["models", "list"]) == 0
    assert "No models installed" in capsys.readouterr().out
    assert main(["models", "install", str(src)]) == 0
    model_store.registered.append(ID)
    assert f'gym.make("gym_drex:{ID}")' in capsys.readouterr().out
    assert main(["models", "list"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["ID", "ENV", "SOURCE", "CORR", "SIZE"]
    assert table[1].split()[:4] == [ID, "HalfCheetah-v5", "user", "0.800"]
    assert main(["models", "list", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["source"] == "user"
    assert main(["models", "info", ID]) == 0
    info = capsys.readouterr().out.splitlines()
    assert info[0] == f"{ID} (user model): a learned reward for HalfCheetah-v5"
    assert 8 <= len(info) <= 15, info  # a summary for people, not the card
    fields = dict(line.strip().split(":", 1) for line in info[1:])
    assert fields["held out"].strip() == "pearson 0.800, spearman 0.750, pair accuracy 0.900"
    assert fields["reward"].strip() == "R(s'), computed by numpy"  # a linear net
    assert fields["files"].strip().startswith("README.txt (")  # the folder's files, sized
    assert "card.json (" in fields["files"] and "model.onnx (" in fields["files"]
    assert fields["needs"].strip() == "nothing to install"
    assert main(["models", "info", ID, "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == store.get_model(ID).card  # the card as is
    assert main(["models", "install", str(src)]) == 1
    assert "already installed" in capsys.readouterr().err
    assert main(["models", "info", "DREX-Nope-v0"]) == 1
    assert "No model `DREX-Nope-v0`" in capsys.readouterr().err
    assert main(["models", "remove", ID]) == 0
    assert main(["models", "remove", ID]) == 1


def test_cli_list_marks_a_shadowed_bundled_model(model_store, src, capsys, tmp_path, monkeypatch):
    bundled = tmp_path / "bundled"
    write_model_folder(bundled / "cheetah", model_id=ID)
    monkeypatch.setattr(store, "bundled_models_dir", lambda: bundled)
    store.install(src, force=True)
    model_store.registered.append(ID)
    assert main(["models", "list"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    assert [r[:4] for r in rows] == [[ID, "HalfCheetah-v5", "bundled", "(shadowed)"],
                                     [ID, "HalfCheetah-v5", "user", "0.800"]]
    assert main(["models", "list", "--json"]) == 0
    listed = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [(r["source"], r["active"]) for r in listed] == [("bundled", False), ("user", True)]
    assert gym.spec(ID).kwargs["reward_model"] == listed[1]["path"]


def test_cli_models_imports_no_torch(model_store, python):
    _run_python(python, model_store, "import sys; from gym_drex.cli import main; "
                "main(['models', 'list']); assert 'torch' not in sys.modules, 'torch imported'")


def test_sha256_file(tmp_path):
    p = tmp_path / "x"
    p.write_bytes(np.arange(10, dtype=np.uint8).tobytes())
    assert sha256_file(p) == hashlib.sha256(bytes(range(10))).hexdigest()


def test_readme_table_matches_the_bundled_cards():
    """README's pretrained-models table is the bundled cards' figures, rounded as shown."""
    import re
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    rows = [line for line in readme.splitlines() if line.startswith("| `DREX-")]
    cards = {e.id: e.card for e in store.find_models("bundled")}
    assert sorted(r.split("`")[1] for r in rows) == sorted(cards)

    def number(cell: str) -> float:
        return float(re.match(r"\s*\**([-0-9.]+)", cell).group(1))

    for row in rows:
        cells = row.strip("|").split("|")
        card = cards[cells[0].strip().strip("`")]
        m = card["metrics"]
        assert card["env_id"] in cells[1]
        shown = [number(cells[i]) for i in (2, 4, 5, 6, 8)]
        want = [round(m["demo_mean_return"]), round(m["pair_accuracy"], 3),
                round(m["pearson"], 3), round(m["spearman"], 3), round(card["fit_time_s"])]
        assert shown == want, cells[0]
        # column 7, r on oracle PPO play: the bundled model's row in its fidelity results
        short = card["env_id"].split("-")[0].lower()
        fidelity = json.loads((Path(__file__).resolve().parents[1] / "benchmarks" / "results"
                               / f"fidelity_{short}.json").read_text())  # fmt: skip
        (row_f,) = [r for r in fidelity["rows"] if r["model"].startswith("models/")]
        assert row_f["sha256"] == card["sha256"], f"{cells[0]}: fidelity scored another file"
        assert number(cells[7]) == round(row_f["pearson"], 3), cells[0]


# -------------------------------------------------- a model whose env needs a missing extra
MISSING = "drex_test_not_installed"  # a module that no test environment has
NEEDS_ID = "DREX-TestNeedsExtra-v0"


@pytest.fixture
def needs_extra(model_store, monkeypatch):
    """A user model whose base env is ``drex_test_not_installed:Maze-v0``, a module that
    ENV_EXTRAS (monkeypatched) says the robotics extra installs."""
    from gym_drex import _base_env

    monkeypatch.setitem(_base_env.ENV_EXTRAS, MISSING, "robotics")
    folder = model_store.add("maze", model_id=NEEDS_ID, env_id=f"{MISSING}:Maze-v0", obs_dim=8)
    assert model_store.register() == [NEEDS_ID]  # registered although its env cannot be made
    return folder


def test_the_extra_of_each_env_module_is_stated_once():
    from gym_drex._base_env import ENV_EXTRAS, needs

    assert ENV_EXTRAS == {"gymnasium_robotics": "robotics"}
    assert needs("HalfCheetah-v5") is None  # Gymnasium's MuJoCo envs come with gym-drex
    assert needs(f"{MISSING}.envs:Maze-v0") == f"the module {MISSING!r}, which is not installed"


def test_making_a_model_whose_env_needs_a_missing_extra_names_the_extra(needs_extra):
    want = (rf"`base_env_id` '{MISSING}:Maze-v0' needs the module '{MISSING}', which is not "
            r"installed; install the robotics extra: pip install 'gym-drex\[robotics\]'")
    with pytest.raises(ModuleNotFoundError, match=want) as e:
        gym.make(NEEDS_ID)
    assert e.value.name == MISSING
    with pytest.raises(ModuleNotFoundError, match=want):
        gym.make_vec(NEEDS_ID, num_envs=2)


def test_models_list_and_info_say_what_a_model_needs(needs_extra, capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(store, "bundled_models_dir", lambda: tmp_path / "no-bundled-models")
    assert main(["models", "list"]) == 0
    header, row = capsys.readouterr().out.splitlines()
    assert header.split() == ["ID", "ENV", "SOURCE", "CORR", "SIZE", "NEEDS"]
    assert row.startswith(NEEDS_ID)
    assert row.endswith("  the robotics extra (pip install 'gym-drex[robotics]')")
    assert main(["models", "list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed["needs"] == "the robotics extra (pip install 'gym-drex[robotics]')"
    assert main(["models", "info", NEEDS_ID]) == 0
    info = capsys.readouterr().out
    assert "  needs:      the robotics extra (pip install 'gym-drex[robotics]')\n" in info
    assert main(["models", "remove", NEEDS_ID]) == 0  # a model it cannot make still goes


def test_models_list_has_no_needs_column_when_nothing_is_missing(model_store, src, capsys):
    store.install(src)
    model_store.registered.append(ID)
    assert main(["models", "list"]) == 0
    assert capsys.readouterr().out.splitlines()[0].split() == ["ID", "ENV", "SOURCE", "CORR",
                                                              "SIZE"]  # fmt: skip


def test_installing_a_model_whose_env_needs_a_missing_extra_names_it(model_store, tmp_path,
                                                                     monkeypatch):  # fmt: skip
    from gym_drex import _base_env

    monkeypatch.setitem(_base_env.ENV_EXTRAS, MISSING, "robotics")
    folder = write_model_folder(tmp_path / "maze", model_id=NEEDS_ID,
                                env_id=f"{MISSING}:Maze-v0", obs_dim=8)  # fmt: skip
    with pytest.raises(ModuleNotFoundError, match=r"`env_id` in card\.json of .* needs the "
                       r"module .*pip install 'gym-drex\[robotics\]'"):  # fmt: skip
        store.install(folder)
    assert store.find_models("user") == []


# ------------------------------------------------------------------ the import graph
RUNTIME = ("reward_model", "_model_file", "_affine", "_format", "_base_env", "_archive",
           "store", "registration", "wrappers", "demos", "_demos_checks")  # fmt: skip


def _imports(module: str) -> set[str]:
    import ast
    from pathlib import Path

    import gym_drex

    tree = ast.parse((Path(gym_drex.__file__).parent / f"{module}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            found |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
    return found


@pytest.mark.parametrize("module", RUNTIME)
def test_the_runtime_imports_no_torch_and_no_training_half(module):
    bad = {m for m in _imports(module)
           if m.split(".")[0] == "torch" or m.startswith(("gym_drex.fit", "gym_drex.bench",
                                                          "gym_drex.cli"))}  # fmt: skip
    assert not bad, f"gym_drex/{module}.py imports {sorted(bad)}"


def test_the_store_imports_neither_registration_nor_what_imports_it():
    """registration imports the store; the store tells it of changes through listeners."""
    assert not {m for m in _imports("store")
                if m.startswith(("gym_drex.registration", "gym_drex.wrappers"))}  # fmt: skip
    assert not {m for m in _imports("reward_model") if m.startswith("gym_drex.store")}
