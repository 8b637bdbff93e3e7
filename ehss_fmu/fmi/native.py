"""Non-Python FMI hosts: the FMI shim build step and a C host check.

pythonfmu's binary needs libpython but does not declare it, so C hosts (Simulink,
Dymola, OMSimulator, the ecos CLI, any ``dlopen`` with RTLD_LOCAL) fail with
``undefined symbol: _Py_NoneStruct``. Two remedies, both tested:

* ``LD_PRELOAD=<libpython>`` when starting the host (works with any build);
* ``ehss build --link-libpython``: the FMI shim that every build puts in front of the
  pythonfmu binary (``ehss_fmu/fmi/csrc/fmi_shim.c``; it also turns logged errors into fmi2Error)
  additionally loads this Python's libpython with RTLD_GLOBAL. Trade-off: the FMU is
  then tied to this Python installation (its path and version).

Either way the embedded interpreter must find numpy: it uses the libpython's own
installation; for a virtual environment, set ``PYTHONPATH`` to its site-packages
(:func:`python_env`).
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

import fmpy
from fmpy import extract, read_model_description

CSRC = Path(__file__).resolve().parent / "csrc"
SHIM_SOURCE = CSRC / "fmi_shim.c"
HOST_SOURCE = CSRC / "fmi2_cosim_host.c"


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


def python_env() -> dict[str, str]:
    """Environment for a non-Python host: PYTHONPATH with this interpreter's packages."""
    env = dict(os.environ)
    paths = [p for p in sys.path if p and ("site-packages" in p or "dist-packages" in p)]
    env["PYTHONPATH"] = os.pathsep.join([*paths, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def compile_kernel(dest: Path) -> Path | None:
    """Compile the plant kernel (:mod:`ehss_fmu.model.kernel`) into ``dest``; None without
    a C compiler. No floating-point contraction: the kernel must round like the Python
    path."""
    from ..model import kernel

    cc = compiler()
    if cc is None:
        return None
    dest.mkdir(parents=True, exist_ok=True)
    target = dest / kernel.LIBRARY.name
    subprocess.run(
        [cc, "-shared", "-fPIC", "-O2", "-ffp-contract=off",
         f'-DEHSS_KERNEL_HASH="{kernel.source_hash()}"',
         "-o", str(target), str(kernel.SOURCES[0]), "-lm"],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    return target


def install_shim(fmu: Path, with_libpython: bool = False) -> None:
    """Put the FMI shim in front of the linux64 binary of ``fmu`` (in place).

    The shim reports fmi2Error when the FMU logged an error during a call (pythonfmu
    alone can only answer fmi2Discard or fmi2Fatal) and, ``with_libpython``, loads this
    Python's libpython with RTLD_GLOBAL so non-Python hosts need no LD_PRELOAD.
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("the FMI shim needs a C compiler (gcc) on this machine")
    defines = [f'-DLIBPYTHON="{libpython()}"'] if with_libpython else []
    with tempfile.TemporaryDirectory(prefix="ehss_shim_") as tmp:
        tmp_dir = Path(tmp)
        with zipfile.ZipFile(fmu) as zf:
            names = zf.namelist()
            so_names = [n for n in names if n.startswith("binaries/linux64/") and n.endswith(".so")]
            if len(so_names) != 1 or so_names[0].endswith("_pythonfmu.so"):
                raise RuntimeError(f"{fmu}: expected one pythonfmu linux64 binary, got {so_names}")
            so_name = so_names[0]
            original = zf.read(so_name)
        shim = tmp_dir / "shim.so"
        subprocess.run(
            [cc, "-shared", "-fPIC", "-O2", *defines, f"-I{fmi_headers()}",
             "-o", str(shim), str(SHIM_SOURCE), "-ldl"],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
        rebuilt = tmp_dir / "rebuilt.fmu"
        with (
            zipfile.ZipFile(fmu) as src,
            zipfile.ZipFile(rebuilt, "w", zipfile.ZIP_DEFLATED) as dst,
        ):
            for item in src.infolist():
                if item.filename == so_name:
                    dst.writestr(so_name.replace(".so", "_pythonfmu.so"), original)
                    dst.write(shim, so_name)
                else:
                    dst.writestr(item, src.read(item.filename))
        shutil.move(str(rebuilt), fmu)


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
    preload: bool = False,
) -> subprocess.CompletedProcess:
    """Run plant.fmu + controller.fmu of ``folder`` in the C host; CSV at work/c_host.csv."""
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
    env = python_env()
    if preload:
        env["LD_PRELOAD"] = str(libpython())
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=600)
