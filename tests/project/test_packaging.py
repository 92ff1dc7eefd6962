"""The distribution: wheel and sdist build, pass ``twine check``, and the installed wheel works on its own.

Built offline from the working tree's files (tracked and new, not ignored) with the installed setuptools; the
wheel goes into a fresh virtual environment that borrows the dependencies from this one
(``--system-site-packages``, ``--no-deps``), and tests of the library run there against the installed copy.
"""

import shutil
import subprocess
import sys
import tarfile
import textwrap
import venv
import zipfile
from pathlib import Path

import pytest

import hocbf
from tests.conftest import REPO_ROOT

pytest.importorskip("build")
pytest.importorskip("twine")

pytestmark = pytest.mark.slow

ROOT = REPO_ROOT
LIBRARY_TESTS = tuple(f"hocbf/{name}" for name in ("test_system.py", "test_system_step.py", "test_lie.py",
                                                    "test_barrier.py", "test_public_api.py"))


def _run(*args, cwd=None, env=None):
    out = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, f"{args}\n{out.stdout[-4000:]}\n{out.stderr[-4000:]}"
    return out.stdout


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> Path:
    """``dist/`` with the wheel and the sdist of a copy of the working tree."""
    src, out = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("dist")
    listed = _run("git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", cwd=ROOT)
    for name in filter(None, listed.split("\0")):
        path = ROOT / name
        if path.is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, src / name)
    _run(sys.executable, "-m", "build", "--no-isolation", "--sdist", "--wheel", "--outdir", out, src)
    return out


def test_wheel_and_sdist_pass_twine_check(dist):
    files = sorted(dist.iterdir())
    assert [f.name for f in files] == [f"hocbf-{hocbf.__version__}-py3-none-any.whl",
                                       f"hocbf-{hocbf.__version__}.tar.gz"]
    assert "PASSED" in _run(sys.executable, "-m", "twine", "check", "--strict", *files)


def test_the_wheel_carries_the_typing_marker_and_the_kernel_source(dist):
    names = zipfile.ZipFile(next(dist.glob("*.whl"))).namelist()
    assert {"hocbf/py.typed", "hocbf/qp/planar_kernel.c", "hocbf/qp/qp_checks.c", "feasibility/__init__.py",
            "perception/__init__.py"} <= set(names)
    assert not [n for n in names if n.startswith(("tests/", "examples/", "benchmarks/"))]
    sdist = tarfile.open(next(dist.glob("*.tar.gz"))).getnames()
    top = f"hocbf-{hocbf.__version__}"
    assert {f"{top}/pyproject.toml", f"{top}/README.md", f"{top}/hocbf/py.typed"} <= set(sdist)


def test_the_installed_wheel_runs_and_passes_its_tests(dist, tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, system_site_packages=True, with_pip=True)
    python = env_dir / "bin" / "python"
    _run(python, "-m", "pip", "install", "-q", "--no-deps", "--no-index", next(dist.glob("*.whl")))
    work = tmp_path / "work"                          # no source tree here: imports find the installed copy
    (work / "tests").mkdir(parents=True)
    for name in ("conftest.py", *LIBRARY_TESTS):
        shutil.copy2(ROOT / "tests" / name, work / "tests" / Path(name).name)
    smoke = textwrap.dedent(
        f"""
        import importlib.metadata, pathlib
        import casadi as ca
        import hocbf
        from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter

        assert pathlib.Path(hocbf.__file__).is_relative_to({str(env_dir)!r}), hocbf.__file__
        assert importlib.metadata.version("hocbf") == hocbf.__version__
        p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
        di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
        sf = SafetyFilter(ConstraintSet([HOCBF(di, 1 - p, penalties=[1.0, 1.0], name="wall")]), -2.0, 2.0)
        u, info = sf.filter([0.0, 1.0], [1.0])          # the wall row: a <= 1 - p - 2 v = -1
        print(float(u[0]), info.status)
        """
    )
    env = {"PATH": str(env_dir / "bin"), "HOME": str(tmp_path), "HOCBF_CACHE_DIR": str(tmp_path / "cache")}
    assert _run(python, "-c", smoke, cwd=work, env=env).split() == ["-1.0", "optimal"]
    _run(python, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests", cwd=work, env=env)
