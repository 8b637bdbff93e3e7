"""Build the two FMUs (pythonfmu) and pack the SSP (``ehss build``).

``build_all(out)`` writes ``out/plant.fmu``, ``out/controller.fmu`` and ``out/ehss.ssp``
(the SSD and every ``.ssv`` of ``ssp/`` plus both FMUs under ``resources/``). Each FMU
bundles the ``ehss_fmu`` core as a project file, so a host needs only Python with numpy.
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from pathlib import Path

from . import ssp

PACKAGE_DIR = Path(__file__).resolve().parent
ROOT = PACKAGE_DIR.parent
SCRIPTS = {
    "plant": ROOT / "plant_fmu" / "ehss_plant.py",
    "controller": ROOT / "controller_fmu" / "ehss_controller.py",
}


def _core_copy(tmp: Path) -> Path:
    """A clean copy of the core package (no caches) to bundle as a project file."""
    dest = tmp / "ehss_fmu"
    shutil.copytree(PACKAGE_DIR, dest, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return dest


def _documentation(name: str, tmp: Path) -> Path:
    """A folder with ``index.html`` for the FMU ``name``."""
    from . import controllers, plant
    from .fmu_metadata import documentation_html
    from .fmu_tables import controller_table, plant_table

    folder = tmp / "documentation"
    folder.mkdir()
    if name == "plant":
        text = documentation_html("EHSS plant FMU", plant.__doc__ or "", plant_table())
    else:
        text = documentation_html(
            "EHSS controller FMU", controllers.__doc__ or "", controller_table()
        )
    (folder / "index.html").write_text(text, encoding="utf-8")
    return folder


def build_fmu(name: str, out: Path) -> Path:
    """Build ``out/<name>.fmu`` for ``name`` in ('plant', 'controller')."""
    from pythonfmu.builder import FmuBuilder

    from .fmu_metadata import postprocess_fmu
    from .fmu_tables import controller_table, plant_table

    script = SCRIPTS[name]
    if not script.exists():
        raise FileNotFoundError(f"FMU script {script} is missing (run from a source checkout)")
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="ehss_build_") as tmp:
        core = _core_copy(Path(tmp))
        dest = out / f"{name}.fmu"
        FmuBuilder.build_FMU(
            script,
            dest=dest,
            project_files=[core],
            documentation_folder=_documentation(name, Path(tmp)),
            canGetAndSetFMUstate=True,
            canSerializeFMUstate=True,
        )
    postprocess_fmu(dest, plant_table() if name == "plant" else controller_table())
    return dest


def pack_ssp(
    out: Path,
    fmus: dict[str, Path] | None = None,
    name: str = "ehss.ssp",
    ssd_text: str | None = None,
) -> Path:
    """Zip the SSD, the parameter sets and the FMUs into ``out/<name>``.

    ``ssd_text`` replaces the default system description (e.g. other bindings from
    :func:`ehss_fmu.ssp.system_description`).
    """
    fmus = fmus or {fmu: out / f"{fmu}.fmu" for fmu in SCRIPTS}
    path = out / name
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for entry, text in ssp.sources().items():
            if entry == ssp.SSD_NAME:
                zf.writestr(entry, ssd_text if ssd_text is not None else text)
            else:
                zf.writestr(f"resources/{entry}", text)
        for fmu_name, fmu in fmus.items():
            zf.write(fmu, f"resources/{fmu_name}.fmu")
    return path


STAMP = ".ehss-build-stamp"


def source_stamp(link_libpython: bool = False) -> str:
    """Hash of everything that goes into the FMUs (core, slave scripts, shim)."""
    import hashlib

    digest = hashlib.sha256(f"link_libpython={link_libpython}".encode())
    for folder in (PACKAGE_DIR, *(p.parent for p in SCRIPTS.values()), ROOT / "host"):
        for path in sorted(folder.glob("*")):
            if path.is_file() and path.suffix in (".py", ".c"):
                digest.update(path.name.encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()


def is_current(out: Path) -> bool:
    """True if ``out`` holds both FMUs and the SSP built from the current sources."""
    stamp = out / STAMP
    files = [out / "plant.fmu", out / "controller.fmu", out / "ehss.ssp"]
    if not (stamp.exists() and all(f.exists() for f in files)):
        return False
    recorded = stamp.read_text().strip()
    return recorded in (source_stamp(False), source_stamp(True))


def build_all(out: Path | str = "build", link_libpython: bool = False) -> dict[str, Path]:
    """Build both FMUs and the SSP into ``out``; returns their paths.

    Where a C compiler exists, each FMU's linux64 binary gets the FMI shim (fmi2Error for
    logged errors); ``link_libpython`` makes it load libpython as well, so non-Python
    hosts need no LD_PRELOAD (see :mod:`ehss_fmu.native_host`; ties the FMUs to this
    Python installation).
    """
    from .native_host import compiler, install_shim

    out = Path(out)
    fmus = {name: build_fmu(name, out) for name in SCRIPTS}
    if compiler() is not None:
        for fmu in fmus.values():
            install_shim(fmu, with_libpython=link_libpython)
    elif link_libpython:
        raise RuntimeError("--link-libpython needs a C compiler (gcc) on this machine")
    else:
        import warnings

        warnings.warn(
            "no C compiler: the FMUs keep pythonfmu's plain binary, which reports a "
            "rejected parameter or input as fmi2Discard/fmi2Fatal instead of fmi2Error",
            stacklevel=2,
        )
    paths = {**fmus, "ssp": pack_ssp(out, fmus)}
    (out / STAMP).write_text(source_stamp(link_libpython) + "\n")
    return paths
