"""Prints where, relative to an install prefix, the Python package `isoneedle` is installed.

Usage: python3 -s python_install_dir.py PREFIX   (run by python/CMakeLists.txt at configure time
with the interpreter the module is built for, PYTHONPATH unset; tests/package/python_install_test.py
applies the same rule).

The rule: the first entry of the interpreter's own search path (sys.path, without the user's site
folder and PYTHONPATH) that lies under PREFIX as PREFIX/lib*/.../site-packages or .../dist-packages;
for PREFIX=/usr/local with Debian's python3 that is lib/python3.X/dist-packages, which it searches,
so that `import isoneedle` works without PYTHONPATH after `cmake --install`. A prefix the
interpreter does not search (/opt/..., a scratch folder) gets lib/python3/dist-packages, to be
named in PYTHONPATH.
"""
import os
import sys

FALLBACK = os.path.join("lib", "python3", "dist-packages")


def install_dir(prefix, search_path=None):
    """The folder, relative to `prefix`, for a package; `search_path` defaults to sys.path."""
    prefix = os.path.normpath(os.path.abspath(prefix))
    for entry in sys.path if search_path is None else search_path:
        if not entry:
            continue
        entry = os.path.normpath(os.path.abspath(entry))
        if os.path.commonpath([prefix, entry]) != prefix or entry == prefix:
            continue
        relative = os.path.relpath(entry, prefix)
        parts = relative.split(os.sep)
        if len(parts) >= 2 and parts[0].startswith("lib") and parts[-1] in ("site-packages", "dist-packages"):
            return relative
    return FALLBACK


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python_install_dir.py PREFIX")
    print(install_dir(sys.argv[1]).replace(os.sep, "/"))
