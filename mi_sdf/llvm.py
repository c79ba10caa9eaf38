"""Locate a libLLVM that Dr.Jit's LLVM backend can use.

Dr.Jit 1.5 loads libLLVM when ``drjit`` is first imported (measured: a
DRJIT_LIBLLVM_PATH that names nothing is reported by ``import drjit``) and
reads ``DRJIT_LIBLLVM_PATH`` to find it. LLVM 15 and 16 abort the process on
the first kernel (``Cannot select: ... fminimum``), so the system default on
Debian 12 must not be picked up.

:func:`configure` runs when ``mi_sdf`` is imported: it points
``DRJIT_LIBLLVM_PATH`` at the newest suitable libLLVM it finds (in time for
Dr.Jit only if ``mi_sdf`` is imported before ``mitsuba`` and ``drjit``) and
never raises, so ``import mi_sdf`` works on a machine without libLLVM (for
the ``cuda_*`` variants). The check runs when an ``llvm_*`` variant is
selected, from a Mitsuba variant callback: if nothing usable was found, or
the libLLVM Dr.Jit actually loaded is older than 17, it raises
:class:`LLVMNotFoundError` with the install instruction. (Where Dr.Jit
loaded no libLLVM at all, ``mi.set_variant`` fails with Dr.Jit's own
ImportError before the callback runs; :func:`check`, which ``mi-sdf`` calls
before setting a variant, gives this module's message.)

``MI_SDF_LLVM_SEARCH_PATH`` (folders separated by ``:``), when set, replaces
the system's loader cache and standard library folders as the places
searched.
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


#: Why no libLLVM could be configured at import (None: one was).
_problem = None


def _major(filename):
    m = _NAME.match(filename)
    if not m:
        return None
    return int(m.group(1) or m.group(2))


def _search_dirs():
    custom = os.environ.get("MI_SDF_LLVM_SEARCH_PATH")
    if custom is not None:
        return [d for d in custom.split(os.pathsep) if d], False
    return list(_SEARCH_DIRS), True


def _candidates():
    """Yield (major, path) for every libLLVM the system's loader knows about."""
    seen = set()
    dirs, use_ldconfig = _search_dirs()
    if use_ldconfig:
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
    for d in dirs:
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
    """Point Dr.Jit at a working libLLVM; return the path used, or None.

    A user-set ``DRJIT_LIBLLVM_PATH`` always wins (it must exist). Never
    raises: when nothing usable is found, the reason is kept and
    :func:`check` raises it once an ``llvm_*`` variant is selected.
    """
    global _problem
    _problem = None
    user = os.environ.get("DRJIT_LIBLLVM_PATH")
    path = None
    if user:
        if os.path.exists(user):
            path = user
        else:
            _problem = f"DRJIT_LIBLLVM_PATH={user!r} does not exist. " + INSTALL_HINT
    else:
        path = find_libllvm()
        if path is None:
            _problem = INSTALL_HINT
        else:
            os.environ["DRJIT_LIBLLVM_PATH"] = path
    _install_variant_check()
    return path


def check(variant=None):
    """Raise :class:`LLVMNotFoundError` if ``variant`` (default: the current
    one) is an ``llvm_*`` variant and no usable libLLVM is configured."""
    if variant is None:
        import mitsuba as mi
        variant = mi.variant()
    if not variant or not variant.startswith("llvm_"):
        return
    if _problem is not None:
        raise LLVMNotFoundError(_problem)


def _on_variant(old, new):
    """Variant callback: the check, then the version Dr.Jit actually loaded."""
    check(new)
    if new and new.startswith("llvm_"):
        loaded = _loaded_major()
        if loaded is not None and loaded < MIN_LLVM_MAJOR:
            raise LLVMNotFoundError(
                f"Dr.Jit loaded libLLVM {loaded} "
                f"(DRJIT_LIBLLVM_PATH={os.environ.get('DRJIT_LIBLLVM_PATH')!r}), which "
                f"aborts its first kernel. " + INSTALL_HINT)


def _loaded_major():
    """Major version of the libLLVM Dr.Jit has loaded, or None (not yet)."""
    try:
        import drjit as dr
        version = dr.detail.llvm_version()
    except Exception:
        return None
    return version[0] if version and version[0] > 0 else None


_installed = False


def _install_variant_check():
    global _installed
    if _installed:
        return
    import mitsuba as mi
    mi.detail.add_variant_callback(_on_variant)
    _installed = True
