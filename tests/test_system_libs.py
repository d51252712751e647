"""scripts/check_system_libs.py: a shared object whose library is gone is reported with the package
to install; libraries the environment itself provides are not."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "check_system_libs.py"


def _build(tmp: Path, name: str, links: list[str], libdir: Path) -> Path:
    src = tmp / f"{name}.c"
    src.write_text("int f(void) { return 1; }\n")
    out = tmp / "venv" / "site-packages" / f"{name}.so"
    out.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(out), str(src), f"-L{libdir}", "-Wl,--no-as-needed",
                    *[f"-l{x}" for x in links]], check=True, capture_output=True)
    return out


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("ldd") is None, reason="needs gcc and ldd")
def test_missing_library_is_named_with_its_package(tmp_path):
    lib = tmp_path / "fake"
    lib.mkdir()
    # stand-ins for a system library (libusb-1.0) and one the venv bundles
    for soname in ("usb-1.0", "bundled"):
        c = tmp_path / f"{soname}.c"
        c.write_text("int g(void) { return 2; }\n")
        subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(lib / f"lib{soname}.so"), str(c),
                        f"-Wl,-soname,lib{soname}.so.9"], check=True, capture_output=True)
    _build(tmp_path, "needs_usb", ["usb-1.0"], lib)
    _build(tmp_path, "needs_bundled", ["bundled"], lib)
    shutil.copy(lib / "libbundled.so", tmp_path / "venv" / "site-packages" / "libbundled.so.9")  # the venv provides it
    r = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "venv")], capture_output=True, text=True)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "missing libusb-1.0.so.9" in lines[0] and "apt-get install libusb-1.0-0" in lines[0]
    assert "needs_usb.so" in lines[0]
    # once the library can be found (here: on the loader's path under its soname), the check passes
    shutil.copy(lib / "libusb-1.0.so", lib / "libusb-1.0.so.9")
    ok = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "venv")], capture_output=True, text=True,
                        env={"LD_LIBRARY_PATH": str(lib), "PATH": "/usr/bin:/bin"})
    assert ok.returncode == 0 and "are present" in ok.stdout, ok.stderr
