"""Generate C for CasADi functions, compile it once, and cache the shared library by hash.

The key hashes everything the code depends on (the model fingerprint, the horizon and step
settings, compiler and flags, the CasADi version and the *source* of the modules that build
the expressions), so a second start with the same model loads the ``.so`` in milliseconds
without even building the symbolic graph. Libraries are written to a temporary name and
renamed into place, so no reader ever sees a half-written file; and a builder holds an
exclusive lock (``fcntl.flock`` on ``<library>.lock``) while it compiles, so a second
process wanting the same library (the evaluation's episode workers) waits for the first
and loads its result instead of compiling it again. The lock is released by the OS if its
holder dies, and a library found after waiting counts as cached.

``compile=False`` skips code generation and evaluates the functions in CasADi's virtual
machine (slower, no compiler needed): what the fast tests use.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import casadi as ca

from cadelac.codegen.split import split_functions
from cadelac.config import bounded, check_fields
from cadelac.errors import CadelacError
from cadelac.io.atomic import atomic_path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no inter-process lock
    fcntl = None  # type: ignore[assignment]


class CompilationError(CadelacError):
    """The C compiler failed on generated model code."""


@dataclass(frozen=True)
class BuildOptions:
    """How the MPC's model functions are turned into executable code.

    Attributes:
        compile: generate C and compile it (False: CasADi virtual machine).
        flags: compiler flags (the default and the benchmark: ``-O2 -march=native``;
            ``-O1`` or ``-O0`` compile faster, for tests).
        compiler: C compiler executable.
        threads: OpenMP threads over the horizon's stages (1 = serial, no OpenMP).
        cache_dir: where libraries live; default ``$CADELAC_CACHE_DIR`` or ``~/.cache/cadelac``.
    """

    compile: bool = True
    flags: tuple[str, ...] = ("-O2", "-march=native")
    compiler: str = "gcc"
    threads: int = bounded(1, ge=1, le=256)
    cache_dir: Path | None = None

    def __post_init__(self) -> None:
        check_fields(self)

    def resolved_cache_dir(self) -> Path:
        if self.cache_dir is not None:
            return Path(self.cache_dir)
        env = os.environ.get("CADELAC_CACHE_DIR")
        return Path(env) if env else Path.home() / ".cache" / "cadelac"


#: Cheap flags for tests and quick experiments: fast to compile, slower code.
FAST_BUILD = BuildOptions(flags=("-O1",))


class BuildInfo(NamedTuple):
    """What happened when the functions were obtained."""

    cached: bool  # True: loaded an existing library (possibly after waiting for its builder)
    key: str  # cache key (hex)
    path: Path | None  # the shared library (None in VM mode)
    build_s: float  # time to build the symbolic graph + generate C [s]
    compile_s: float  # time spent in the C compiler [s]
    load_s: float  # time to load the library [s]
    wait_s: float = 0.0  # time spent waiting for another process building it [s]


@contextlib.contextmanager
def _build_lock(path: Path) -> Iterator[float]:
    """Hold an exclusive lock on ``path`` (created if missing); yields the wait time [s]."""
    t0 = time.perf_counter()
    with open(path, "a+b") as fh:
        if fcntl is not None:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield time.perf_counter() - t0
        finally:
            if fcntl is not None:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def source_digest(files: Sequence[str | Path]) -> str:
    """SHA-256 over the bytes of ``files`` (the generator's own source code)."""
    h = hashlib.sha256()
    for f in files:
        h.update(Path(f).read_bytes())
    return h.hexdigest()


@functools.cache
def host_isa() -> str:
    """The machine and its CPU feature flags: what ``-march=native`` compiles for. Part of
    every cache key, so a cache directory shared by different CPUs (an NFS home) never hands
    one of them code with instructions it lacks."""
    flags = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                flags = line.split(":", 1)[1].strip()
                break
    return f"{platform.machine()} {flags}"


def cache_key(parts: Sequence[str], options: BuildOptions) -> str:
    h = hashlib.sha256()
    for p in (
        *parts,
        host_isa(),
        str(getattr(ca, "__version__", "unknown")),
        options.compiler,
        *options.flags,
        str(options.threads),
    ):
        h.update(p.encode())
        h.update(b"\0")
    return h.hexdigest()


def load_or_build(
    prefix: str,
    key_parts: Sequence[str],
    names: Sequence[str],
    build: Callable[[], Sequence[ca.Function]],
    options: BuildOptions,
    extra_sources: Sequence[str] = (),
) -> tuple[dict[str, ca.Function], BuildInfo]:
    """The functions ``names`` from the cache, or built, compiled and cached.

    Args:
        prefix: file-name prefix of the library.
        key_parts: strings identifying the model and settings.
        names: the function names, in the order ``build`` returns them.
        build: creates the CasADi functions (only called on a cache miss).
        options: compilation options.
        extra_sources: C sources compiled and linked into the library (hand-written
            kernels the generated code calls, e.g. :mod:`cadelac.codegen.delan_kernel`);
            their text is part of the cache key.

    Raises:
        CompilationError: when the compiler fails (its stderr is in the message).
    """
    key = cache_key(
        [*key_parts, *(hashlib.sha256(x.encode()).hexdigest() for x in extra_sources)], options
    )
    if not options.compile:
        t0 = time.perf_counter()
        fs = list(build())
        return dict(zip(names, fs, strict=True)), BuildInfo(
            False, key, None, time.perf_counter() - t0, 0.0, 0.0
        )
    directory = options.resolved_cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    lib = directory / f"{prefix}_{key[:20]}.so"
    build_s = compile_s = wait_s = 0.0
    cached = lib.exists()
    if not cached:
        with _build_lock(lib.with_name(lib.name + ".lock")) as wait_s:
            cached = lib.exists()  # another process built it while we waited
            if not cached:
                build_s, compile_s = _generate_and_compile(
                    prefix, key, lib, build, options, extra_sources
                )
    t2 = time.perf_counter()
    out = {n: ca.external(n, str(lib)) for n in names}
    return out, BuildInfo(cached, key, lib, build_s, compile_s, time.perf_counter() - t2, wait_s)


def _compile(
    source: Path, lib: Path, options: BuildOptions, extra_sources: Sequence[str] = ()
) -> None:
    """Compile generated C ``source`` (and ``extra_sources``) into the shared library ``lib``
    (several units in parallel when :func:`split_functions` finds large functions)."""
    omp = ["-fopenmp"] if options.threads > 1 else []
    parts = split_functions(source.read_text())
    if parts is None and extra_sources:
        parts = [source.read_text()]
    if parts is not None:
        parts = [*parts, *extra_sources]
    if parts is None:
        cmds = [
            [
                options.compiler,
                "-shared",
                "-fPIC",
                *options.flags,
                *omp,
                "-o",
                str(lib),
                str(source),
                "-lm",
            ]
        ]
    else:
        cmds = []
        for i, text in enumerate(parts):
            unit = source.with_name(f"{source.stem}_part{i}.c")
            unit.write_text(text)
            cmds.append(
                [
                    options.compiler,
                    "-c",
                    "-fPIC",
                    *options.flags,
                    *omp,
                    "-o",
                    str(unit.with_suffix(".o")),
                    str(unit),
                ]
            )
    procs = [
        (cmd, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        for cmd in cmds
    ]
    for cmd, proc in procs:
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise CompilationError(f"compiling failed ({' '.join(cmd)}):\n{err[-4000:]}")
    if parts is not None:
        objs = [c[c.index("-o") + 1] for c in cmds]
        link = [options.compiler, "-shared", *omp, "-o", str(lib), *objs, "-lm"]
        proc2 = subprocess.run(link, capture_output=True, text=True, check=False)
        if proc2.returncode != 0:
            raise CompilationError(f"linking failed ({' '.join(link)}):\n{proc2.stderr[-4000:]}")


def _install(built: Path, lib: Path) -> None:
    """Copy ``built`` to ``lib`` atomically (a staged copy in ``lib``'s directory, then a
    rename), so a concurrent reader never loads a half-written library."""
    with atomic_path(lib, hidden=True, error=CompilationError) as staged:
        shutil.copyfile(built, staged)


def _generate_and_compile(
    prefix: str,
    key: str,
    lib: Path,
    build: Callable[[], Sequence[ca.Function]],
    options: BuildOptions,
    extra_sources: Sequence[str] = (),
) -> tuple[float, float]:
    """Generate C for ``build()``'s functions and compile it to ``lib`` (atomic rename);
    returns (build_s, compile_s)."""
    t0 = time.perf_counter()
    fs = list(build())
    with tempfile.TemporaryDirectory(prefix="cadelac_cg_") as tmp:
        cname = f"{prefix}_{key[:20]}.c"
        gen = ca.CodeGenerator(cname, {"with_header": False, "verbose": False})
        for f in fs:
            gen.add(f)
        gen.generate(tmp + os.sep)
        build_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        tmp_lib = Path(tmp) / "lib.so"
        _compile(Path(tmp) / cname, tmp_lib, options, extra_sources)
        compile_s = time.perf_counter() - t1
        _install(tmp_lib, lib)
    return build_s, compile_s


def compile_c_library(name: str, source: str, options: BuildOptions) -> Path:
    """A shared library of the C ``source``, compiled once into the cache directory (keyed
    by the source, compiler and flags) and returned from there afterwards.

    Raises:
        CompilationError: when the compiler fails.
    """
    key = cache_key([source], options)
    directory = options.resolved_cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    lib = directory / f"{name}_{key[:12]}.so"
    if lib.exists():
        return lib
    with _build_lock(lib.with_name(lib.name + ".lock")):
        if lib.exists():
            return lib
        with tempfile.TemporaryDirectory(prefix="cadelac_cc_") as tmp:
            src = Path(tmp) / f"{name}.c"
            src.write_text(source)
            cmd = [
                options.compiler,
                "-shared",
                "-fPIC",
                *options.flags,
                "-o",
                str(src.with_suffix(".so")),
                str(src),
                "-lm",
            ]
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                raise CompilationError(
                    f"compiling failed ({' '.join(cmd)}):\n{proc.stderr[-4000:]}"
                )
            _install(src.with_suffix(".so"), lib)
    return lib
