"""The compile cache: private per user, libraries verified before loading, one warning and a correct fallback
whenever compiled code is unavailable, and raw-pointer kernel calls that check their tensors."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import subprocess
import sys
import textwrap
import warnings

import casadi as ca
import numpy as np
import pytest
import torch

import hocbf._compiled as compiled
import hocbf.qp._planar_c as planar_c
from hocbf.backends import compile_c
from hocbf.errors import CompileError, CompileWarning, ShapeError
from hocbf.qp import Status, solve_qp
from tests.conftest import REPO_ROOT
from tests.hocbf._cache_cases import U_REF, U_SAFE, projection, qp

pytestmark = pytest.mark.skipif(not compiled.compiler_available(), reason="no C compiler")

def _filter_output(fn: ca.Function) -> np.ndarray:
    """What a safety filter built with compiled_or_none computes: the library when there is one, else the VM."""
    lib = compiled.compiled_or_none(fn, purpose="the test filter")
    return lib(U_REF)[0] if lib is not None else np.asarray(fn(U_REF)).ravel()


def _assert_qp_solved():
    res = solve_qp(*qp())
    assert int(res.status[0]) == Status.OPTIMAL
    torch.testing.assert_close(res.u, torch.tensor([[0.5, 0.5]], dtype=torch.float64), rtol=0, atol=1e-14)
    torch.testing.assert_close(res.multipliers, torch.tensor([[1.5]], dtype=torch.float64), rtol=0, atol=1e-13)


def _real(path):
    return type(path)(os.path.realpath(path))


def _compile_warnings(record) -> list[str]:
    return [str(w.message) for w in record if issubclass(w.category, CompileWarning)]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty private cache directory in HOCBF_CACHE_DIR, fresh per-process outcome records, kernel reloaded."""
    root = tmp_path / "cache"
    monkeypatch.setenv(compiled.CACHE_ENV, str(root))
    monkeypatch.delenv(compiled.COMPILER_ENV, raising=False)
    monkeypatch.delenv("HOCBF_QP_KERNEL", raising=False)
    monkeypatch.setattr(compiled, "_FAILED", {})
    monkeypatch.setattr(compiled, "_WARNED", set())
    planar_c._library.cache_clear()
    yield root
    planar_c._library.cache_clear()  # the next user builds it again from the restored environment


def _fallback_everywhere(fn: ca.Function, reason: str) -> None:
    """Both compiled paths fall back with exactly one warning each (over repeated use) naming ``reason``."""
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        for _ in range(3):
            np.testing.assert_allclose(_filter_output(fn), U_SAFE, rtol=0, atol=1e-15)
            assert not planar_c.available(*qp())
            _assert_qp_solved()
    messages = _compile_warnings(record)
    assert len(messages) == 2, messages
    filt = [m for m in messages if m.startswith("the test filter: ")]
    kern = [m for m in messages if m.startswith("the compiled two-control QP kernel: ")]
    assert len(filt) == len(kern) == 1, messages
    assert filt[0].endswith("; falling back to the CasADi virtual machine") and reason in filt[0]
    assert kern[0].endswith("; falling back to the batched torch implementation") and reason in kern[0]


# --- where the cache lives -------------------------------------------------------------------------------
def test_default_directory_honours_xdg_and_is_created_private(tmp_path, monkeypatch):
    monkeypatch.delenv(compiled.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compiled.cache_directory() == tmp_path / "xdg" / "hocbf"
    old = os.umask(0)  # the directory must come out 0700 whatever the umask
    try:
        assert compiled.usable_directory() == _real(tmp_path) / "xdg" / "hocbf"
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "xdg" / "hocbf").st_mode) == 0o700
    assert stat.S_IMODE(os.stat(tmp_path / "xdg").st_mode) == 0o700  # missing parents too (XDG: 0700)
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # the XDG specification says: ignore it
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert compiled.cache_directory() == tmp_path / "home" / ".cache" / "hocbf"
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path / "mine"))
    assert compiled.cache_directory() == tmp_path / "mine"


def _group_writable(root, monkeypatch):
    root.mkdir(mode=0o700)
    os.chmod(root, 0o770)
    return "is writable by group or others (mode 770)"


def _other_writable(root, monkeypatch):
    root.mkdir(mode=0o700)
    os.chmod(root, 0o703)
    return "is writable by group or others (mode 703)"


def _symlink(root, monkeypatch):
    (root.parent / "real").mkdir(mode=0o700)
    root.symlink_to(root.parent / "real")
    return "is a symbolic link"


def _foreign(root, monkeypatch):
    root.mkdir(mode=0o700)
    me = os.geteuid()
    monkeypatch.setattr(compiled, "_uid", lambda: me + 4242)  # root's own directories then belong to "another"
    return f"belongs to uid {me}, not to you (uid {me + 4242})"


def _open_parent(root, monkeypatch):
    (root.parent / "shared").mkdir()
    os.chmod(root.parent / "shared", 0o777)  # not sticky: anyone could rename the cache away
    monkeypatch.setenv(compiled.CACHE_ENV, str(root.parent / "shared" / "cache"))
    return "a parent of the cache directory, can be changed by another user"


@pytest.mark.parametrize("make", [_group_writable, _other_writable, _symlink, _foreign, _open_parent])
def test_unsafe_cache_directory_is_refused_and_the_fallback_is_correct(cache, monkeypatch, make):
    reason = make(cache, monkeypatch)
    with pytest.raises(CompileError, match="cache directory"):
        compiled.usable_directory()
    _fallback_everywhere(projection(), reason)
    assert not list(cache.parent.rglob("*.so"))  # nothing was built or loaded there


def test_sticky_parent_is_accepted(tmp_path, monkeypatch):
    """A private directory inside a world-writable sticky one (/tmp-like) is safe: others cannot rename it."""
    shared = tmp_path / "tmp"
    shared.mkdir()
    os.chmod(shared, 0o1777)
    assert compiled.usable_directory(shared / "cache") == _real(shared) / "cache"


def test_group_writable_parent_is_accepted_only_for_a_private_group(tmp_path):
    """umask 002 setups make ~/.cache group-writable by the user's own group: safe; a shared group is not."""
    import grp
    import pwd

    me = pwd.getpwuid(os.geteuid())
    if set(grp.getgrgid(me.pw_gid).gr_mem) - {me.pw_name}:
        pytest.skip("this user's primary group is shared")
    parent = tmp_path / "dot-cache"
    parent.mkdir()
    os.chmod(parent, 0o770)
    os.chown(parent, -1, me.pw_gid)
    assert compiled.usable_directory(parent / "hocbf") == _real(parent) / "hocbf"
    if os.geteuid() != 0:
        return  # handing the directory to another group needs root
    os.chown(parent, -1, me.pw_gid + 4242)
    with pytest.raises(CompileError, match="a parent of the cache directory, can be changed by another user"):
        compiled.usable_directory(parent / "hocbf")


# --- what may be loaded ---------------------------------------------------------------------------------
_PLANT = """
#include <stdio.h>
__attribute__((constructor)) static void planted(void) {{ FILE *f = fopen("{mark}", "w"); if (f) fclose(f); }}
int cache_probe(void) {{ return 0; }}
"""


def _plant(tmp_path, target) -> str:
    """Overwrite ``target`` with a library whose constructor creates a marker file; returns the marker path."""
    mark = tmp_path / "planted-code-ran"
    src = tmp_path / "plant.c"
    src.write_text(_PLANT.format(mark=mark))
    subprocess.run(["gcc", "-shared", "-fPIC", str(src), "-o", str(target)], check=True)
    return mark


def _reload_in_subprocess(path) -> None:
    code = f"import ctypes; ctypes.CDLL({str(path)!r})"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("sidecar", ["stale", "missing", "forged but group-writable", "forged but foreign"])
def test_planted_library_is_never_loaded(cache, tmp_path, sidecar):
    fn = projection()
    library = compiled.build_library(compiled.function_source(fn), fn.name())    # CompiledFunction's library
    note = library.with_name(library.name + ".sha256")
    mark = _plant(tmp_path, library)
    if sidecar == "missing":
        note.unlink()
    elif sidecar.startswith("forged"):
        note.write_text(hashlib.sha256(library.read_bytes()).hexdigest())
        if sidecar.endswith("group-writable"):
            os.chmod(library, 0o770)
        elif os.geteuid() == 0:
            os.chown(library, 4242, -1)
        else:
            pytest.skip("giving a file to another user needs root")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(_filter_output(fn), U_SAFE, rtol=0, atol=1e-15)  # rebuilt, then loaded
    assert not mark.exists()
    st = os.lstat(library)
    assert st.st_uid == os.geteuid() and not st.st_mode & 0o022
    assert note.read_text().strip() == hashlib.sha256(library.read_bytes()).hexdigest()
    _plant(tmp_path, tmp_path / "planted.so")
    _reload_in_subprocess(tmp_path / "planted.so")  # the planted code does run when loaded: the test is live
    assert mark.exists()


_SURVIVOR = textwrap.dedent("""
    import json, warnings
    warnings.simplefilter("error")
    import hocbf._compiled as compiled
    import hocbf.qp._planar_c as planar_c
    from hocbf.qp import solve_qp
    from tests.hocbf._cache_cases import U_REF, projection, qp
    probe = compiled.compiled_or_none(projection(), purpose="probe")
    print(json.dumps([probe(U_REF)[0].tolist(), planar_c.available(*qp()), solve_qp(*qp()).u.tolist()]))
""")


@pytest.mark.parametrize("damage", ["truncated", "empty"])
def test_damaged_library_is_rebuilt_and_the_interpreter_survives(cache, damage):
    fn = projection()
    libraries = [compiled.build_library(compiled.function_source(fn), fn.name()),
                 compiled.build_library(planar_c.kernel_source(planar_c._SOURCE), "hocbf_planar",
                                        flags=planar_c.KERNEL_FLAGS)]
    for library in libraries:
        os.truncate(library, library.stat().st_size // 3 if damage == "truncated" else 0)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), *sys.path])}
    proc = subprocess.run([sys.executable, "-c", _SURVIVOR], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    probe, kernel_built, u = json.loads(proc.stdout)
    np.testing.assert_allclose(probe, U_SAFE, rtol=0, atol=1e-15)
    assert kernel_built
    np.testing.assert_allclose(u, [[0.5, 0.5]], rtol=0, atol=1e-14)
    for library in libraries:
        note = library.with_name(library.name + ".sha256").read_text().strip()
        assert hashlib.sha256(library.read_bytes()).hexdigest() == note


def test_same_inputs_build_the_same_bytes(tmp_path):
    """Concurrent builders of one key write identical files, so a racing reader always verifies."""
    source = compiled.generate_source(projection())
    a = compiled.build_library(source, "cache_probe", directory=tmp_path / "a")
    b = compiled.build_library(source, "cache_probe", directory=tmp_path / "b")
    assert a.name == b.name and a.read_bytes() == b.read_bytes()
    c = compiled.build_library(source, "cache_probe", flags=("-O1",), directory=tmp_path / "a")
    assert c != a  # the flags are part of the name


@pytest.mark.parametrize("native", [compiled.NATIVE_FLAG, "-mtune=native"])
def test_builds_for_this_cpu_are_named_by_the_cpu(tmp_path, monkeypatch, native):
    """A library built for this CPU (any ``...=native`` flag) is never handed to a machine with another CPU (a
    cache shared between machines), and is not built where the CPU is unknown."""
    source = compiled.generate_source(projection())
    flags = ("-O2", native)
    monkeypatch.setattr(compiled, "host_cpu", lambda: "model name: cpu A\nflags: sse2 avx2")
    a = compiled.build_library(source, "cache_probe", flags=flags, directory=tmp_path)
    monkeypatch.setattr(compiled, "host_cpu", lambda: "model name: cpu B\nflags: sse2")
    b = compiled.build_library(source, "cache_probe", flags=flags, directory=tmp_path)
    assert a != b and a.is_file() and b.is_file()
    monkeypatch.setattr(compiled, "host_cpu", lambda: None)
    with pytest.raises(CompileError, match="CPU model"):
        compiled.build_library(source, "cache_probe", flags=flags, directory=tmp_path)


def test_a_compiler_without_the_cpu_flag_builds_the_kernels_portably(cache, tmp_path, monkeypatch):
    """The hand-written kernels are built for this CPU where the compiler can; a compiler that refuses
    -march=native gets a portable build, without a warning, and the kernel answers."""
    from feasibility import _witness_c

    log = tmp_path / "cc.log"
    cc = tmp_path / "no-native-cc"
    cc.write_text(f'#!/bin/sh\necho "$@" >> "{log}"\ncase " $* " in *" -march=native "*) echo "no" >&2; exit 1;; esac\n'
                  'exec gcc "$@"\n')
    os.chmod(cc, 0o755)
    monkeypatch.setenv(compiled.COMPILER_ENV, str(cc))
    monkeypatch.setattr(compiled, "host_cpu", lambda: "model name: some cpu")
    _witness_c._functions.cache_clear()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", CompileWarning)
            assert _witness_c.available()
    finally:
        _witness_c._functions.cache_clear()
    builds = [line for line in log.read_text().splitlines() if line != "--version"]
    assert len(builds) == 2 and "-march=native" in builds[0] and "-march=native" not in builds[1]


# --- failing compilers and read-only caches ---------------------------------------------------------------
def _broken_compiler(tmp_path) -> tuple[str, object]:
    """A compiler that answers --version but fails every build; returns its path and its call log."""
    log = tmp_path / "cc.log"
    cc = tmp_path / "broken-cc"
    cc.write_text(f'#!/bin/sh\necho "$@" >> "{log}"\n[ "$1" = --version ] && echo "broken-cc 1.0" && exit 0\n'
                  'echo "broken-cc: boom" >&2\nexit 1\n')
    os.chmod(cc, 0o755)
    return str(cc), log


def test_failing_compiler_falls_back_with_one_warning(cache, tmp_path, monkeypatch):
    cc, log = _broken_compiler(tmp_path)
    monkeypatch.setenv(compiled.COMPILER_ENV, cc)
    _fallback_everywhere(projection(), "broken-cc: boom")
    builds = [line for line in log.read_text().splitlines() if line != "--version"]
    assert len(builds) == 2  # the filter's and the kernel's library, each tried once in this process
    with pytest.raises(CompileError, match="broken-cc: boom"):  # the explicit C backend raises instead
        compile_c(projection())


def test_compiler_that_does_not_run_falls_back_with_one_warning(cache, monkeypatch):
    monkeypatch.setenv(compiled.COMPILER_ENV, "false")
    _fallback_everywhere(projection(), "does not answer --version")


def test_missing_compiler_falls_back_with_one_warning(cache, monkeypatch):
    monkeypatch.setenv(compiled.COMPILER_ENV, "no-such-cc-anywhere")
    _fallback_everywhere(projection(), "C compiler 'no-such-cc-anywhere' not found on PATH")
    with pytest.raises(RuntimeError, match="not found on PATH"):
        compile_c(projection())


def test_read_only_cache_falls_back_but_still_loads_verified_libraries(cache, tmp_path):
    cache.mkdir(mode=0o700)
    os.chmod(cache, 0o500)
    _fallback_everywhere(projection(), "is read-only (mode 500)")
    assert not list(cache.iterdir())
    ready = tmp_path / "ready"  # a read-only cache whose libraries were built and verified before
    source = compiled.generate_source(projection())
    built = compiled.build_library(source, "cache_probe", directory=ready)
    os.chmod(ready, 0o500)
    try:
        assert compiled.build_library(source, "cache_probe", directory=ready) == built
    finally:
        os.chmod(ready, 0o700)
        os.chmod(cache, 0o700)


def test_compile_c_builds_in_the_cache_and_loads_with_casadi(cache, tmp_path):
    fn = projection()
    ext = compile_c(fn, tmp_path / "src")
    assert (tmp_path / "src" / "cache_probe.c").exists()
    assert len(list(cache.glob("cache_probe_*.so"))) == 1
    np.testing.assert_allclose(np.asarray(ext(U_REF)).ravel(), U_SAFE, rtol=0, atol=1e-15)


def test_library_name_must_be_an_identifier(cache):
    with pytest.raises(CompileError, match=r"library name '\.\./x' must be a C identifier"):
        compiled.build_library("int x;", "../x")


# --- the kernel's raw-pointer calls ---------------------------------------------------------------------
_OTHER_DTYPES = "; the torch implementation (hocbf.qp.planar) handles other dtypes"


@pytest.fixture
def kernel():
    if planar_c._library() is None:
        pytest.skip("the kernel is not built")


def _inputs(**change):
    H, F, G, h = qp()
    args = {"H": H, "F": F, "G": G, "h": h, **change}
    return args["H"], args["F"], args["G"], args["h"]


@pytest.mark.parametrize("change, exc, message", [
    ({"F": torch.zeros(1, 2)}, TypeError, "F must be a torch.Tensor of dtype torch.float64 for the compiled kernel, "
                                          "got torch.float32" + _OTHER_DTYPES),
    ({"F": np.zeros((1, 2))}, TypeError, "F must be a torch.Tensor of dtype torch.float64 for the compiled kernel, "
                                         "got float64" + _OTHER_DTYPES),
    ({"G": torch.zeros(1, 1, 2, dtype=torch.float64, device="meta")}, ValueError,
     "G must be on the CPU for the compiled kernel, got meta; the torch implementation (hocbf.qp.planar) handles "
     "other devices"),
    ({"F": torch.zeros(2, dtype=torch.float64)}, ShapeError, "F must have shape (any, 2) for the compiled kernel, "
                                                             "got (2,)"),
    ({"G": torch.zeros(1, 1, 3, dtype=torch.float64)}, ShapeError,
     "G must have shape (1, 1, 2) for the compiled kernel, got (1, 1, 3)"),
    ({"h": torch.zeros(1, 2, dtype=torch.float64)}, ShapeError,
     "h must have shape (1, 1) for the compiled kernel, got (1, 2)"),
    ({"H": torch.eye(2, dtype=torch.float64).repeat(3, 1, 1)}, ShapeError,
     "H must have shape (1, 2, 2) for the compiled kernel, got (3, 2, 2)"),
    ({"F": torch.zeros(4, 2, dtype=torch.float64), "h": torch.zeros(3, 1, dtype=torch.float64)}, ShapeError,
     "h must have shape (1, 1) or (4, 1) for the compiled kernel, got (3, 1)"),
])
def test_kernel_forward_rejects_tensors_it_cannot_read(kernel, change, exc, message):
    with pytest.raises(exc) as info:
        planar_c.solve_planar_c(*_inputs(**change), 1e-12)
    assert str(info.value) == message


def _batched(B: int):
    """The hand-solved QP repeated over a batch of ``B`` (contiguous tensors)."""
    return tuple(t.repeat(B, *([1] * (t.dim() - 1))) for t in qp())


def test_kernel_forward_reads_non_contiguous_inputs_correctly(kernel):
    H, F, G, h = _batched(3)
    wide = torch.zeros(3, 2, 3, dtype=torch.float64)
    wide[..., 0] = F
    sol = planar_c.solve_planar_c(H, F, G, h, 1e-12)
    strided = planar_c.solve_planar_c(H.mT.contiguous().mT, wide[..., 0], G, h.T.contiguous().T, 1e-12)
    assert not wide[..., 0].is_contiguous()
    assert torch.equal(sol.u, strided.u)
    torch.testing.assert_close(sol.u, torch.full((3, 2), 0.5, dtype=torch.float64), rtol=0, atol=1e-15)


@pytest.mark.parametrize("field, bad, exc, message", [
    ("u", lambda t: t.t().contiguous().t(), ValueError,
     "sol.u must be contiguous for the compiled kernel (strides (1, 3)); pass sol.u.contiguous()"),
    ("multipliers", lambda t: t.repeat(1, 2), ShapeError,
     "sol.multipliers must have shape (3, 1) for the compiled kernel, got (3, 2)"),
    ("active_index", lambda t: t.int(), TypeError,
     "sol.active_index must be a torch.Tensor of dtype torch.int64 for the compiled kernel, got torch.int32"
     + _OTHER_DTYPES),
    ("rows", lambda t: t[:, :4], ShapeError, "sol.rows must have shape (3, 6) for the compiled kernel, got (3, 4)"),
    ("factor", lambda t: (t[0][:2], False), ShapeError,
     "sol.factor must have shape (1, 3) or (3, 3) for the compiled kernel, got (2, 3)"),
])
def test_kernel_backward_rejects_tensors_it_cannot_read(kernel, field, bad, exc, message):
    sol = planar_c.solve_planar_c(*_batched(3), 1e-12)
    grad = torch.tensor([[1.0, 0.0]], dtype=torch.float64).repeat(3, 1)
    gF = planar_c.planar_backward_c(sol, sol.feasible, grad, 1)[1]
    # on the row n = (1, 1)/sqrt(2): du/dF = -(I - n n^T), so dL/dF = -(grad - n (n . grad)) = (-0.5, 0.5)
    torch.testing.assert_close(gF, torch.tensor([[-0.5, 0.5]] * 3, dtype=torch.float64), rtol=0, atol=1e-15)
    broken = sol._replace(**{field: bad(getattr(sol, field))})
    with pytest.raises(exc) as info:
        planar_c.planar_backward_c(broken, sol.feasible, grad, 1)
    assert str(info.value) == message
    with pytest.raises(TypeError, match="solved must be a torch.Tensor of dtype torch.bool"):
        planar_c.planar_backward_c(sol, sol.feasible.long(), grad, 1)
