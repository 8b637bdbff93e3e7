"""Any FMI host: the FMI shim build step and a C host check.

pythonfmu's binary uses the Python C API without depending on libpython, so alone it
loads only in a process that already has Python (fmpy, libcosimpy, ecospy); a C host
(the ecos CLI, Simulink, OMSimulator, any ``dlopen`` with RTLD_LOCAL) fails with
``undefined symbol: _Py_NoneStruct``. Every build puts the FMI shim
(``csrc/fmi_shim.c``) in front of it: the shim uses the process's Python if there is one
and otherwise loads libpython of the build's version itself (``EHSS_LIBPYTHON``, the
build-time path, then the loader's path) with RTLD_GLOBAL, and makes numpy importable
from the build's site-packages recorded in ``resources/ehss_python.cfg``
(``EHSS_SITE_PACKAGES`` overrides it). See ``docs/hosts.md``. Only linux64 gets the
shim; the win64 binary stays as pythonfmu ships it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from types import ModuleType

import fmpy
import numpy  # the core's one dependency: where it lives goes on the list
from fmpy import extract, read_model_description

from ..model import kernel

CSRC = Path(__file__).resolve().parent / "csrc"
SHIM_SOURCE = CSRC / "fmi_shim.c"
HOST_SOURCE = CSRC / "fmi2_cosim_host.c"
#: The shim's configuration inside an FMU.
CONFIG_ENTRY = "resources/ehss_python.cfg"
#: The variable table the shim checks value references against (docs/robustness.md).
VARIABLES_ENTRY = "resources/ehss_variables.txt"
#: Variables a native host run drops, so that the FMU's own search is what is tested.
_HOST_UNSET = ("PYTHONPATH", "PYTHONHOME", "LD_PRELOAD", "EHSS_LIBPYTHON", "EHSS_SITE_PACKAGES")


def libpython() -> Path:
    """The shared libpython of the running interpreter."""
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    path = Path(sysconfig.get_config_var("LIBDIR") or "") / name
    if not sysconfig.get_config_var("Py_ENABLE_SHARED") or not path.exists():
        raise RuntimeError(
            f"this Python ({sys.executable}) has no shared libpython ({path}); non-Python "
            "hosts need a Python built with --enable-shared"
        )
    return path


def fmi_headers() -> Path:
    """The standard FMI 2.0 headers shipped with fmpy."""
    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").exists():
        raise RuntimeError(f"fmpy's FMI headers are missing in {path}")
    return path


def compiler() -> str | None:
    """The C compiler, if any."""
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def python_version() -> str:
    """``major.minor`` of the running interpreter: the Python the FMUs are built for."""
    return f"{sys.version_info.major}.{sys.version_info.minor}"


def build_libpython() -> str:
    """The shared libpython the shim tries after ``EHSS_LIBPYTHON``; "" if there is none."""
    try:
        return str(libpython())
    except RuntimeError:
        return ""


def compile_kernel(dest: Path, module: ModuleType = kernel) -> Path | None:
    """Compile a compiled step into ``dest``: the plant's (:mod:`ehss_fmu.model.kernel`,
    the default) or the controller's (``module`` = :mod:`ehss_fmu.control.kernel`); None
    without a C compiler (:func:`compile_library`).
    """
    dest.mkdir(parents=True, exist_ok=True)
    return compile_library(module.SOURCES[0], dest / module.LIBRARY.name, module.source_hash())


def compile_library(source: Path, target: Path, source_hash: str | None) -> Path | None:
    """Compile ``source`` into the shared library ``target`` with ``EHSS_KERNEL_HASH`` set
    (None without a C compiler). Written to a temporary file and renamed, so that a
    process loading ``target`` meanwhile never sees half a file.

    The code must round like the Python it mirrors: no floating-point contraction (no
    fused multiply-add), and no builtin pow (gcc turns ``pow(x, 2.0)`` into ``x * x``;
    Python's ``x ** 2`` calls libm's pow, which can differ from it in the last bit)."""
    cc = compiler()
    if cc is None:
        return None
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}_", suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        subprocess.run(
            [cc, "-shared", "-fPIC", "-O2", "-ffp-contract=off", "-fno-builtin-pow",
             f'-DEHSS_KERNEL_HASH="{source_hash}"', "-o", tmp, str(source), "-lm"],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def site_packages() -> list[str]:
    """The build environment's package folders (a virtual environment's included)."""
    paths = sysconfig.get_paths()
    found = [paths["purelib"], paths["platlib"], str(Path(numpy.__file__).resolve().parents[1])]
    return [p for i, p in enumerate(found) if p not in found[:i] and Path(p).is_dir()]


def python_config(libpython_path: str | None = None) -> str:
    """Text of ``resources/ehss_python.cfg``: what the shim needs to run the FMU."""
    lib = build_libpython() if libpython_path is None else libpython_path
    return (
        "# ehss build: the Python this FMU was built with (docs/hosts.md).\n"
        "# The shim reads site_packages; EHSS_SITE_PACKAGES overrides it.\n"
        f"python_version={python_version()}\n"
        f"libpython={lib}\n"
        f"site_packages={os.pathsep.join(site_packages())}\n"
    )


def variables_text(fmu: Path) -> str:
    """Text of ``resources/ehss_variables.txt``: the GUID, then per variable its value
    reference, type letter (R, I, B, S), causality, variability and name."""
    md = read_model_description(str(fmu))
    lines = [f"guid={md.guid}"]
    for v in md.modelVariables:
        if any(ch.isspace() for ch in v.name):
            raise RuntimeError(f"{fmu}: variable name {v.name!r} contains white space")
        lines.append(f"{v.valueReference} {v.type[0]} {v.causality} {v.variability} {v.name}")
    return "\n".join(lines) + "\n"


def compile_shim(out: Path, libpython_path: str | None = None) -> Path:
    """Compile the FMI shim for this Python into ``out``; returns the shared library.

    ``libpython_path`` replaces the build-time libpython path (default: this Python's).
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("the FMI shim needs a C compiler (gcc) on this machine")
    lib = build_libpython() if libpython_path is None else libpython_path
    if '"' in lib or "\\" in lib:
        raise RuntimeError(f"libpython path {lib!r} cannot be compiled into the shim")
    shim = out / "shim.so"
    subprocess.run(
        [cc, "-shared", "-fPIC", "-O2", "-Wall", "-ffp-contract=off",
         f'-DEHSS_PY_VERSION="{python_version()}"', f'-DEHSS_LIBPYTHON_BUILD="{lib}"',
         f"-I{fmi_headers()}", "-o", str(shim), str(SHIM_SOURCE), "-ldl", "-lpthread", "-lm"],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    return shim


def install_shim(fmu: Path, libpython_path: str | None = None) -> None:
    """Put the FMI shim in front of the linux64 binary of ``fmu`` (in place).

    The shim runs the FMU in any host (it loads libpython when the process has no
    Python) and reports fmi2Error when the FMU logged an error during a call (pythonfmu
    alone can only answer fmi2Discard or fmi2Fatal). It also writes
    ``resources/ehss_python.cfg`` and the variable table the shim checks calls against
    (``resources/ehss_variables.txt``). An FMU that has a shim gets the new one.
    ``libpython_path`` replaces the recorded build-time libpython (for tests).
    """
    with tempfile.TemporaryDirectory(prefix="ehss_shim_") as tmp:
        tmp_dir = Path(tmp)
        with zipfile.ZipFile(fmu) as zf:
            names = zf.namelist()
            so_names = [
                n
                for n in names
                if n.startswith("binaries/linux64/")
                and n.endswith(".so")
                and not n.endswith("_pythonfmu.so")
            ]
            if len(so_names) != 1:
                raise RuntimeError(f"{fmu}: expected one pythonfmu linux64 binary, got {so_names}")
            so_name = so_names[0]
            real_name = so_name.replace(".so", "_pythonfmu.so")
            # pythonfmu's binary: already moved aside by an earlier shim, or still in place.
            original = zf.read(real_name if real_name in names else so_name)
        shim = compile_shim(tmp_dir, libpython_path)
        rebuilt = tmp_dir / "rebuilt.fmu"
        with (
            zipfile.ZipFile(fmu) as src,
            zipfile.ZipFile(rebuilt, "w", zipfile.ZIP_DEFLATED) as dst,
        ):
            for item in src.infolist():
                if item.filename in (so_name, real_name, CONFIG_ENTRY, VARIABLES_ENTRY):
                    continue
                dst.writestr(item, src.read(item.filename))
            dst.writestr(real_name, original)
            dst.write(shim, so_name)
            dst.writestr(CONFIG_ENTRY, python_config(libpython_path))
            dst.writestr(VARIABLES_ENTRY, variables_text(fmu))
        shutil.move(str(rebuilt), fmu)


def host_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a native host: this one without Python search or preload settings.

    The FMUs must find Python and numpy by themselves; ``extra`` is added on top.
    """
    env = {k: v for k, v in os.environ.items() if k not in _HOST_UNSET}
    env.update(extra or {})
    return env


def compile_host(out_dir: Path) -> Path:
    """Compile the C host (``csrc/fmi2_cosim_host.c``); returns the executable."""
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC)")
    exe = out_dir / "fmi2_cosim_host"
    subprocess.run(
        [cc, "-O1", "-Wall", f"-I{fmi_headers()}", "-o", str(exe),
         str(HOST_SOURCE), "-ldl"],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    return exe


def run_c_host(
    folder: Path,
    work: Path,
    reference: str = "sine",
    t_end: float = 0.5,
    env: dict[str, str] | None = None,
) -> subprocess.CompletedProcess:
    """Run plant.fmu + controller.fmu of ``folder`` in the C host; CSV at work/c_host.csv.

    The host starts without PYTHONPATH, PYTHONHOME or LD_PRELOAD (:func:`host_env`);
    ``env`` adds variables (e.g. ``EHSS_LIBPYTHON``).
    """
    work.mkdir(parents=True, exist_ok=True)
    exe = compile_host(work)
    dirs, ids, vrs = {}, {}, {}
    for name in ("plant", "controller"):
        md = read_model_description(str(folder / f"{name}.fmu"))
        dirs[name] = extract(str(folder / f"{name}.fmu"), unzipdir=str(work / name))
        ids[name] = md.coSimulation.modelIdentifier
        vrs[name] = {v.name: v.valueReference for v in md.modelVariables}
    p, c = vrs["plant"], vrs["controller"]
    args = [str(exe), dirs["plant"], ids["plant"], dirs["controller"], ids["controller"],
            repr(t_end), "0.001", str(work / "c_host.csv"),
            str(p["u"]), str(p["y"]), str(p["v"]), str(p["p_L"]),
            str(c["y"]), str(c["v"]), str(c["p_L"]), str(c["u"]),
            str(c["reference"]), reference]  # fmt: skip
    return subprocess.run(args, env=host_env(env), capture_output=True, text=True, timeout=600)
