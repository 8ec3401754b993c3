"""Packaging (issue 19): the package carries what its commands need, read through importlib.resources.

The repository's configs/ is the package swarm.examples (one copy, mapped by setup.py), so the
packaged set must be configs/ file for file; `swarm examples DIR` writes it out and never
overwrites; a missing file is one line and exit 2, never a traceback; the version has one source.
The e2e test builds the sdist and the wheel and looks inside them (.ci/run also installs the wheel
into a fresh venv and flies `swarm demo` from it).
"""
from __future__ import annotations

import importlib.metadata
import os
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from pathlib import Path

import pytest

import swarm
from swarm import bundled
from swarm.cli import main

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def repo_configs() -> dict[str, bytes]:
    """configs/ as the package must ship it: every file but the package marker and caches."""
    out = {}
    for p in sorted(CONFIGS.rglob("*")):
        rel = p.relative_to(CONFIGS)
        if p.is_dir() or "__pycache__" in rel.parts or rel.as_posix() == "__init__.py":
            continue
        out[rel.as_posix()] = p.read_bytes()
    return out


def swarm_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm", *args], capture_output=True, text=True, timeout=120,
                          cwd=cwd, env=dict(os.environ, PYTHONPATH=str(ROOT)))


def test_packaged_examples_are_the_repository_configs_file_for_file():
    repo = repo_configs()
    assert repo, "configs/ is empty"
    # every file of configs/ is one the package ships (pyproject's package-data takes **/*.yaml)
    assert all(n.endswith((".yaml", ".yml")) for n in repo), sorted(n for n in repo if not n.endswith(".yaml"))
    assert bundled.example_names() == sorted(repo)
    for name, data in repo.items():
        assert bundled.example_bytes(name) == data, name


def test_the_examples_package_is_configs_itself_not_a_copy():
    """In a checkout (editable install) swarm.examples resolves to the repository's configs/."""
    import importlib.resources

    try:
        root = importlib.resources.files("swarm.examples")
    except ModuleNotFoundError:
        pytest.fail("swarm.examples is not importable: reinstall (pip install -e .) so setup.py maps configs/")
    assert Path(str(root)).resolve() == CONFIGS.resolve()
    assert not (ROOT / "swarm" / "examples").exists(), "a second copy of configs/ inside swarm/"


def test_demo_reads_its_deployment_from_the_package():
    import yaml

    from swarm.sim.demo import demo_source

    assert bundled.DEMO_EXAMPLE in bundled.example_names()
    assert demo_source() == yaml.safe_load((CONFIGS / bundled.DEMO_EXAMPLE).read_text())
    src = (ROOT / "swarm" / "sim" / "demo.py").read_text()
    assert '"configs"' not in src and "parents[" not in src  # nothing reaches next to the source tree


def test_examples_command_writes_the_tree_and_the_airframes(tmp_path, capsys):
    dest = tmp_path / "ex"
    assert main(["examples", str(dest)]) == 0
    written = {p.relative_to(dest).as_posix(): p.read_bytes() for p in dest.rglob("*") if p.is_file()}
    airframes = {f"airframes/{p.name}": p.read_bytes() for p in (ROOT / "sitl" / "airframes").glob("*.yaml")}
    assert written == {**repo_configs(), **airframes}
    assert "wrote" in capsys.readouterr().out
    # a sweep names its base by a relative path: it resolves inside the written tree
    from swarm.sim.sweep import load_sweep

    load_sweep(dest / "sweeps" / "compare_fig4_hexagon_2d.yaml")
    # and a written deployment passes `swarm check`
    assert main(["check", str(dest / bundled.DEMO_EXAMPLE)]) == 0


def test_examples_command_refuses_to_overwrite(tmp_path, capsys):
    dest = tmp_path / "ex"
    assert main(["examples", str(dest)]) == 0
    mine = dest / "paper" / "fig4_hexagon_2d.yaml"
    mine.write_text("# my edits\n")
    capsys.readouterr()
    assert main(["examples", str(dest)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not overwriting" in err[0] and "--force" in err[0], err
    assert mine.read_text() == "# my edits\n"
    assert main(["examples", str(dest), "--force"]) == 0
    assert mine.read_bytes() == (CONFIGS / "paper" / "fig4_hexagon_2d.yaml").read_bytes()


def test_examples_list_and_no_dir(capsys):
    assert main(["examples", "--list"]) == 0
    listed = capsys.readouterr().out.split()
    assert listed == list(bundled.shipped_files()) and bundled.DEMO_EXAMPLE in listed
    assert main(["examples"]) == 1
    assert "swarm examples DIR" in capsys.readouterr().err


@pytest.mark.e2e  # a `swarm` process per case (to see that no traceback reaches the terminal)
@pytest.mark.parametrize("argv", [
    ["check", "{missing}"],
    ["demo", "--config", "{missing}"],
    ["simulate", "{missing}", "--out", "{tmp}/o"],
    ["sitl", "{missing}"],
    ["run", "{missing}", "--dry-run"],
    ["estop", "{missing}"],
    ["sweep", "{missing}", "--out", "{tmp}/o"],
    ["replay", "{missing}", "--out", "{tmp}/o"],
    ["plot", "{missing}"],
], ids=lambda a: a[0])
def test_a_missing_file_is_one_line_and_exit_2(tmp_path, argv):
    missing = tmp_path / "no_such.yaml"
    args = [a.format(missing=missing, tmp=tmp_path) for a in argv]
    r = swarm_cli(*args, cwd=tmp_path)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and len(err) == 1 and str(missing) in err[0], r.stderr
    assert err[0].startswith(f"swarm {argv[0]}: error: ")
    assert not (tmp_path / "o").exists()


@pytest.mark.e2e
def test_check_and_demo_point_to_swarm_examples(tmp_path):
    r = swarm_cli("check", "configs/paper/fig4_hexagon_2d.yaml", cwd=tmp_path)  # the docs' path, outside a checkout
    assert r.returncode == 2 and "swarm examples DIR" in r.stderr and "DIR/paper/fig4_hexagon_2d.yaml" in r.stderr
    r = swarm_cli("demo", "--config", str(tmp_path / "mine.yaml"), cwd=tmp_path)
    assert r.returncode == 2 and "swarm examples DIR" in r.stderr
    # a scenario without vehicles is no deployment to fly: one line, nothing started
    r = swarm_cli("demo", "--config", str(CONFIGS / "paper" / "fig4_hexagon_2d.yaml"), "--out", str(tmp_path / "d"),
                  cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "vehicles" in r.stderr
    assert not (tmp_path / "d").exists()


def test_version_has_one_source_and_swarm_version_prints_it(capsys):
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in meta["project"] and "version" in meta["project"]["dynamic"]
    assert meta["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "swarm.__version__"}
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"swarm {swarm.__version__}"
    assert importlib.metadata.version("ftiss-swarm") == swarm.__version__, "reinstall: pip install -e ."


def test_metadata_is_complete():
    p = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert p["license"] == "MIT" and p["license-files"] == ["LICENSE"]
    assert ("MIT License" in (ROOT / "LICENSE").read_text()
            and "ftiss-swarm developers" in (ROOT / "LICENSE").read_text())
    assert p["requires-python"] == ">=3.11"
    assert {"Homepage", "Source", "Issues", "Documentation"} <= set(p["urls"])
    assert any(c.startswith("Programming Language :: Python :: 3.11") for c in p["classifiers"])
    # an SPDX license expression and a License :: classifier together are rejected by setuptools
    assert not any(c.startswith("License ::") for c in p["classifiers"])


@pytest.mark.e2e
def test_sdist_and_wheel_contents(tmp_path):
    """`python -m build` (the sdist, then the wheel built from it): the wheel holds the examples as
    swarm/examples/, the airframes, the license and full metadata; the sdist the tests and docs."""
    r = subprocess.run([sys.executable, "-m", "build", "--outdir", str(tmp_path), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    ver = swarm.__version__
    whl = tmp_path / f"ftiss_swarm-{ver}-py3-none-any.whl"
    sdist = tmp_path / f"ftiss_swarm-{ver}.tar.gz"
    with zipfile.ZipFile(whl) as z:
        names = set(z.namelist())
        for name, data in repo_configs().items():
            assert z.read(f"swarm/examples/{name}") == data, name
        assert {"sitl/airframes/crazyflie21.yaml", "sitl/airframes/crazyflie21_pid.yaml"} <= names
        assert not any(n.startswith(("tests/", "configs/", "docs/")) for n in names)
        dist = f"ftiss_swarm-{ver}.dist-info"
        assert f"{dist}/licenses/LICENSE" in names
        meta = z.read(f"{dist}/METADATA").decode()
    for field in ("License-Expression: MIT", "Requires-Python: >=3.11", "Project-URL: Homepage",
                  "Classifier: Programming Language :: Python :: 3.11", f"Version: {ver}", "Provides-Extra: mocap"):
        assert field in meta, field
    with tarfile.open(sdist) as t:
        members = {m.name.split("/", 1)[1] for m in t.getmembers() if "/" in m.name}
    for must in ("LICENSE", "README.md", "setup.py", "pyproject.toml", "configs/sitl/experiment_triangle_2d.yaml",
                 "tests/test_packaging.py", "tests/conftest.py", "docs/install.md", "docs/config.md"):
        assert must in members, must
    assert not any("__pycache__" in m for m in members)
