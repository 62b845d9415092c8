"""Assemble the system examples: the load-profile FMU (compiled with gcc from
profile/profile.c), system.ssp (SystemStructure.ssd + both FMUs) and an OSP directory
(OspSystemStructure.xml + both FMUs) around a dcmg FMU.

    python examples/system/assemble.py path/to/paper-4dg.fmu OUT_DIR

writes OUT_DIR/profile.fmu, OUT_DIR/system.ssp and OUT_DIR/osp/. Nothing is downloaded.
"""

import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile
import zipfile

HERE = pathlib.Path(__file__).resolve().parent


def platform_dir() -> str:
    """The FMI 2.0 binaries directory of this machine (linux64, darwin64, win64)."""
    system = {"Linux": "linux", "Darwin": "darwin", "Windows": "win"}[platform.system()]
    return f"{system}64"


def build_profile_fmu(out_dir: pathlib.Path) -> pathlib.Path:
    """Compile profile/profile.c and zip it with its modelDescription.xml."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu = out_dir / "profile.fmu"
    suffix = {"linux": ".so", "darwin": ".dylib", "win": ".dll"}[platform_dir()[:-2]]
    with tempfile.TemporaryDirectory() as tmp:
        lib = pathlib.Path(tmp) / f"profile{suffix}"
        subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-Wall", "-Wextra", "-Werror",
                        "-o", str(lib), str(HERE / "profile" / "profile.c"), "-lm"],
                       check=True)
        with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
            z.write(HERE / "profile" / "modelDescription.xml", "modelDescription.xml")
            z.write(lib, f"binaries/{platform_dir()}/profile{suffix}")
            z.write(HERE / "profile" / "profile.c", "sources/profile.c")
    return fmu


def build_ssp(out: pathlib.Path, microgrid_fmu: pathlib.Path, profile_fmu: pathlib.Path) -> pathlib.Path:
    """system.ssp: SystemStructure.ssd with resources/microgrid.fmu and resources/profile.fmu."""
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        z.write(HERE / "SystemStructure.ssd", "SystemStructure.ssd")
        z.write(microgrid_fmu, "resources/microgrid.fmu")
        z.write(profile_fmu, "resources/profile.fmu")
    return out


def build_osp(out_dir: pathlib.Path, microgrid_fmu: pathlib.Path, profile_fmu: pathlib.Path) -> pathlib.Path:
    """A directory with OspSystemStructure.xml, microgrid.fmu and profile.fmu."""
    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.copy(HERE / "OspSystemStructure.xml", out_dir / "OspSystemStructure.xml")
    shutil.copy(microgrid_fmu, out_dir / "microgrid.fmu")
    shutil.copy(profile_fmu, out_dir / "profile.fmu")
    return out_dir / "OspSystemStructure.xml"


def main(argv):
    if len(argv) != 3:
        sys.exit(__doc__)
    microgrid_fmu, out_dir = pathlib.Path(argv[1]), pathlib.Path(argv[2])
    profile = build_profile_fmu(out_dir)
    print(build_ssp(out_dir / "system.ssp", microgrid_fmu, profile))
    print(build_osp(out_dir / "osp", microgrid_fmu, profile))


if __name__ == "__main__":
    main(sys.argv)
