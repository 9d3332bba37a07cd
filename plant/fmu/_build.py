"""Compile the FMU binary with the system C compiler against the MuJoCo library of the wheel.

The binary is the same for every card (the card's MJCF and settings travel in
``resources/``), so it is built once per (sources, FMI version, MuJoCo,
compiler) and cached under ``$XDG_CACHE_HOME/pegvs/fmu`` (default
``~/.cache``).  A missing compiler or a failed compile raises
:class:`plant.errors.FmuBuildError` with one readable message.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from plant.errors import FmuBuildError

C_DIR = Path(__file__).resolve().parent / "c"
"""The C sources of the FMU (also copied into the FMU's ``sources/``)."""
CORE_SOURCES = ("pegvs_fmu.c", "pegvs_config.c", "pegvs_render.c", "pegvs_conditions.c")
HEADERS = ("pegvs_fmu.h", "pegvs_internal.h")
WRAPPERS = {2: "pegvs_fmi2.c", 3: "pegvs_fmi3.c"}
MODEL_IDENTIFIER = "pegvs_plant"
"""The FMU's model identifier, also the name of its shared library."""
PLATFORM_DIRS = {2: "linux64", 3: "x86_64-linux"}
"""``binaries/<dir>`` of each FMI version on 64-bit Linux."""
CFLAGS = (
    "-std=gnu11",
    "-O2",
    "-fPIC",
    "-shared",
    "-fvisibility=hidden",
    # The variation writes must round exactly like numpy: no implicit fused multiply-adds.
    "-ffp-contract=off",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-pthread",
)


@dataclass(frozen=True)
class Toolchain:
    """Where the compiler, the MuJoCo headers/library and the FMI headers are."""

    compiler: str
    mujoco_include: Path
    mujoco_library: Path  # libmujoco.so.X.Y.Z of the wheel
    fmi_include: Path

    @property
    def mujoco_soname(self) -> str:
        """File name of the MuJoCo library (its soname), e.g. ``libmujoco.so.4.0.1``."""
        return self.mujoco_library.name


def find_toolchain() -> Toolchain:
    """Locate everything the build needs, or raise :class:`FmuBuildError` saying what is missing."""
    compiler = _find_compiler()
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - mujoco is a dependency
        raise FmuBuildError(f"the mujoco package is not importable: {exc}") from None
    mj_dir = Path(mujoco.__file__).resolve().parent
    include = mj_dir / "include"
    libraries = sorted(mj_dir.glob("libmujoco.so.*"))
    if not (include / "mujoco" / "mujoco.h").is_file() or not libraries:
        raise FmuBuildError(
            f"the mujoco wheel at {mj_dir} lacks include/mujoco/mujoco.h or libmujoco.so.*"
        )
    try:
        import fmpy
    except ImportError as exc:  # pragma: no cover - fmpy is a dependency
        raise FmuBuildError(f"the fmpy package is not importable: {exc}") from None
    fmi = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (fmi / "fmi2Functions.h").is_file() or not (fmi / "fmi3Functions.h").is_file():
        raise FmuBuildError(f"fmpy at {fmi.parent} lacks the FMI headers in c-code/")
    return Toolchain(compiler, include, libraries[-1], fmi)


def _find_compiler() -> str:
    env = os.environ.get("CC")
    candidates = [env] if env else ["cc", "gcc", "clang"]
    for name in candidates:
        path = shutil.which(name) if name else None
        if path:
            return path
    looked = f"$CC={env!r}" if env else "cc, gcc, clang"
    raise FmuBuildError(
        f"no C compiler found (looked for {looked}); install one, e.g. Debian's build-essential"
    )


def _cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pegvs" / "fmu"


def _compiler_version(compiler: str) -> str:
    try:
        out = subprocess.run(
            [compiler, "--version"], capture_output=True, text=True, timeout=30, check=False
        )
    except OSError as exc:
        raise FmuBuildError(f"cannot run the C compiler {compiler}: {exc}") from None
    return out.stdout.splitlines()[0] if out.stdout else compiler


def build_key(tc: Toolchain, fmi_version: int) -> str:
    """Hash of everything the binary depends on."""
    h = hashlib.sha256()
    for name in (*CORE_SOURCES, *HEADERS, WRAPPERS[fmi_version]):
        h.update(name.encode())
        h.update((C_DIR / name).read_bytes())
    h.update(str(fmi_version).encode())
    h.update(tc.mujoco_soname.encode())
    h.update((tc.mujoco_include / "mujoco" / "mujoco.h").read_bytes())
    h.update(_compiler_version(tc.compiler).encode())
    h.update(" ".join(CFLAGS).encode())
    return h.hexdigest()[:24]


def build_binary(fmi_version: int, tc: Toolchain | None = None) -> Path:
    """The compiled ``pegvs_plant.so`` for ``fmi_version`` (2 or 3), built if not cached."""
    if fmi_version not in WRAPPERS:
        raise FmuBuildError(f"FMI version must be 2 or 3, got {fmi_version!r}")
    tc = tc or find_toolchain()
    key = build_key(tc, fmi_version)
    target = _cache_root() / f"fmi{fmi_version}-{key}" / f"{MODEL_IDENTIFIER}.so"
    if target.is_file():
        return target
    target.parent.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="build-", dir=target.parent.parent))
    try:
        out = work / target.name
        sources = [str(C_DIR / s) for s in (*CORE_SOURCES, WRAPPERS[fmi_version])]
        cmd = [
            tc.compiler,
            *CFLAGS,
            f"-I{tc.mujoco_include}",
            f"-I{tc.fmi_include}",
            f"-I{C_DIR}",
            *sources,
            "-o",
            str(out),
            f"-L{tc.mujoco_library.parent}",
            f"-l:{tc.mujoco_soname}",
            "-ldl",
            "-lm",
            "-Wl,-rpath,$ORIGIN",
            "-Wl,--no-undefined",
        ]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise FmuBuildError(f"the C compiler {tc.compiler} could not run: {exc}") from None
        if proc.returncode != 0 or not out.is_file():
            first = next(
                (ln for ln in proc.stderr.splitlines() if "error" in ln),
                proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "no output",
            )
            raise FmuBuildError(f"compiling the FMU failed ({tc.compiler}): {first.strip()}")
        final_dir = target.parent
        try:
            os.replace(work, final_dir)
        except OSError:
            if not target.is_file():  # another process did not win the race either
                raise
        return target
    finally:
        if work.exists():
            shutil.rmtree(work, ignore_errors=True)
