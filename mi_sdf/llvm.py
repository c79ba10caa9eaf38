"""Locate a libLLVM that Dr.Jit's LLVM backend can use.

Dr.Jit loads libLLVM the first time an ``llvm_*`` variant is set and reads
``DRJIT_LIBLLVM_PATH`` to find it. LLVM 15 and 16 abort the process on the
first kernel (``Cannot select: ... fminimum``), so the system default on
Debian 12 must not be picked up. This module runs before any variant is set.
"""

import os
import re
import subprocess

#: Oldest major version measured to work with Dr.Jit 1.5 (15 and 16 abort).
MIN_LLVM_MAJOR = 17

_SEARCH_DIRS = (
    "/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/lib/x86_64-linux-gnu",
    "/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib",
)
_NAME = re.compile(r"^libLLVM(?:-(\d+)(?:\.\d+)*\.so(?:\.\d+)*|\.so\.(\d+)(?:\.\d+)*)$")

INSTALL_HINT = (
    "mi_sdf needs libLLVM {min}+ for Mitsuba's llvm_* variants. Install it with "
    "'apt-get install libllvm19' (Debian/Ubuntu), or set DRJIT_LIBLLVM_PATH to the "
    "full path of a libLLVM.so of version {min} or newer."
).format(min=MIN_LLVM_MAJOR)


class LLVMNotFoundError(RuntimeError):
    """No usable libLLVM was found on this system."""


def _major(filename):
    m = _NAME.match(filename)
    if not m:
        return None
    return int(m.group(1) or m.group(2))


def _candidates():
    """Yield (major, path) for every libLLVM the system's loader knows about."""
    seen = set()
    try:
        out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True,
                             timeout=10).stdout
        for line in out.splitlines():
            if "=>" in line:
                path = line.split("=>")[1].strip()
                if path not in seen:
                    seen.add(path)
                    yield _major(os.path.basename(path)), path
    except (OSError, subprocess.SubprocessError):
        pass
    for d in _SEARCH_DIRS:
        try:
            names = os.listdir(d)
        except OSError:
            continue
        for name in names:
            path = os.path.join(d, name)
            if path not in seen:
                seen.add(path)
                yield _major(name), path


def find_libllvm():
    """Return the path of the newest suitable libLLVM, or None."""
    best = None
    for major, path in _candidates():
        if major is None or major < MIN_LLVM_MAJOR or not os.path.exists(path):
            continue
        if best is None or major > best[0]:
            best = (major, path)
    return best[1] if best else None


def configure():
    """Point Dr.Jit at a working libLLVM; return the path used.

    A user-set ``DRJIT_LIBLLVM_PATH`` always wins (it must exist). Raises
    :class:`LLVMNotFoundError` with the install instruction otherwise.
    """
    user = os.environ.get("DRJIT_LIBLLVM_PATH")
    if user:
        if not os.path.exists(user):
            raise LLVMNotFoundError(
                f"DRJIT_LIBLLVM_PATH={user!r} does not exist. " + INSTALL_HINT)
        return user
    path = find_libllvm()
    if path is None:
        raise LLVMNotFoundError(INSTALL_HINT)
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path
