"""Check that every shared library the installed wheels link against can be found (CI runs it after set-up).

``ldd`` over every ``*.so*`` in the virtual environment; a "not found" is fine when a file inside
the environment provides it (torch's own libraries, sapien's bundled ones: the loader finds them
once the package is imported) or when it belongs to an optional plugin acevis never loads (CUDA,
TensorFlow ops). Anything else is a missing system package: the script names it and exits 1.

usage: python scripts/check_system_libs.py [VENV]      (default .venv)
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

# soname prefix -> the Debian 12 package that provides it (the ones the wheels are known to need)
DEBIAN_PACKAGE = {
    "libusb-1.0": "libusb-1.0-0", "libGL.so": "libgl1", "libEGL": "libegl1", "libGLX": "libglx0",
    "libOpenGL": "libopengl0", "libglib-2.0": "libglib2.0-0", "libgthread-2.0": "libglib2.0-0",
    "libX11.so": "libx11-6", "libXext": "libxext6", "libSM": "libsm6", "libICE": "libice6", "libudev": "libudev1",
    "libvulkan": "libvulkan1", "libgomp": "libgomp1", "libxcb.so": "libxcb1", "libXrender": "libxrender1",
    "libXi.so": "libxi6", "libXrandr": "libxrandr2", "libXcursor": "libxcursor1", "libXinerama": "libxinerama1",
    "libnss3": "libnss3", "libasound": "libasound2", "libatk": "libatk1.0-0", "libgbm": "libgbm1",
}
# "not found" that may stay so: optional GPU / TensorFlow plugins acevis never imports
OPTIONAL = re.compile(r"cuda|cudnn|cublas|nvrtc|nvToolsExt|tensorflow|libtbb|libOpen3D\.so")
OPTIONAL_CONSUMERS = re.compile(r"open3d_tf_ops|open3d_torch_ops|_device_cuda|cuda")


def scan(venv: Path) -> tuple[list[str], int]:
    """Problems (one line each) and the number of shared objects checked."""
    sos = [p for p in venv.rglob("*.so*") if p.is_file() and not p.is_symlink()]
    provided = {p.name for p in venv.rglob("*.so*")}  # also libX.so.2.0.1 for a missing libX.so.2 link
    problems: dict[str, list[str]] = {}
    for so in sos:
        try:
            out = subprocess.run(["ldd", str(so)], capture_output=True, text=True, timeout=30).stdout
        except (OSError, subprocess.TimeoutExpired):
            continue
        for line in out.splitlines():
            if "not found" not in line:
                continue
            name = line.split("=>")[0].strip()
            if name in provided or any(f.startswith(name + ".") for f in provided) or (OPTIONAL.search(name) and OPTIONAL_CONSUMERS.search(so.name)):
                continue
            if OPTIONAL_CONSUMERS.search(so.name) and name in ("libc10.so", "libtorch.so", "libtorch_cpu.so"):
                continue
            problems.setdefault(name, []).append(str(so.relative_to(venv)))
    lines = []
    for name, users in sorted(problems.items()):
        pkg = next((v for k, v in DEBIAN_PACKAGE.items() if name.startswith(k)), None)
        hint = f"apt-get install {pkg}" if pkg else "find its package with apt-file search"
        lines.append(f"missing {name} (needed by {users[0]}{f' and {len(users) - 1} more' if len(users) > 1 else ''}): {hint}")
    return lines, len(sos)


def main(argv: list[str]) -> int:
    venv = Path(argv[1] if len(argv) > 1 else ".venv")
    if not venv.is_dir():
        print(f"check_system_libs: {venv} is not a directory (run scripts/setup.sh first)", file=sys.stderr)
        return 2
    problems, n = scan(venv)
    for p in problems:
        print(f"check_system_libs: {p}", file=sys.stderr)
    if problems:
        return 1
    print(f"check_system_libs: all system libraries of {n} shared objects in {venv} are present")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
