#!/usr/bin/env python3
"""Rewrite the manylinux build paths that the ROS 2 PyPI wheels leave in their CMake exports.

The wheels were built in a manylinux container; their ``share/*/cmake/*.cmake`` files name
``/opt/python/cp311-cp311/include/python3.11`` and
``/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include``. CMake refuses imported
targets whose include directories do not exist, so ``rosidl_generate_interfaces`` fails. This script
rewrites both to this interpreter's include directory and ``numpy.get_include()``.

Run it with the venv's python after every install that adds wheels; it is idempotent.
Usage: patch_cmake_paths.py [PREFIX]   (PREFIX defaults to sys.prefix, the venv)
"""

from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

PY_INCLUDE_RE = re.compile(r"/opt/python/cp3\d+-cp3\d+/include/python3\.\d+")
NUMPY_INCLUDE_RE = re.compile(
    r"/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/(?:_)?core/include"
)


def main(argv: list[str]) -> int:
    prefix = Path(argv[1]) if len(argv) > 1 else Path(sys.prefix)
    share = prefix / "share"
    if not share.is_dir():
        print(f"patch_cmake_paths: {share} does not exist", file=sys.stderr)
        return 2
    import numpy

    py_include = sysconfig.get_paths()["include"]
    np_include = numpy.get_include()
    for needed in (Path(py_include, "Python.h"), Path(np_include, "numpy")):
        if not needed.exists():
            print(f"patch_cmake_paths: {needed} does not exist (Python headers missing?)",
                  file=sys.stderr)
            return 2

    patched = 0
    for path in sorted(share.glob("**/*.cmake")):
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            continue
        if "/opt/python/" not in text:
            continue
        new = NUMPY_INCLUDE_RE.sub(np_include, text)
        new = PY_INCLUDE_RE.sub(py_include, new)
        if new != text:
            path.write_text(new, encoding="utf-8")
            patched += 1
    left = []
    for path in sorted(share.glob("**/*.cmake")):
        text = path.read_text(encoding="utf-8", errors="replace")
        if PY_INCLUDE_RE.search(text) or NUMPY_INCLUDE_RE.search(text):
            left.append(str(path))
    print(f"patch_cmake_paths: {patched} file(s) patched in {share} "
          f"(python include {py_include}, numpy include {np_include})")
    if left:
        print("patch_cmake_paths: still unpatched: " + ", ".join(left), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
