"""Rewrite the build-image interpreter paths in the ROS 2 wheels' CMake exports.

The ros-jazzy-* wheels were built in a manylinux image; about 20 exported ``*.cmake`` files under
``$VENV/share`` name that image's Python and numpy include directories, which do not exist here,
so ``find_package`` of any rosidl package fails ("includes non-existent path"). This points them
at the include directories of the venv's own interpreter and numpy. Idempotent.

Usage: python fix_cmake_exports.py VENV
"""

import pathlib
import re
import sys
import sysconfig

import numpy


def main(venv: str) -> int:
    python_include = sysconfig.get_paths()["include"]
    numpy_include = numpy.get_include()
    pattern_numpy = re.compile(r"/opt/python/cp3\d+-cp3\d+/lib/python3\.\d+/site-packages/numpy/_?core/include")
    pattern_python = re.compile(r"/opt/python/cp3\d+-cp3\d+/include/python3\.\d+")
    changed = 0
    for path in pathlib.Path(venv, "share").rglob("*.cmake"):
        text = path.read_text()
        if "/opt/python/" not in text:
            continue
        new = pattern_python.sub(python_include, pattern_numpy.sub(numpy_include, text))
        if new != text:
            path.write_text(new)
            changed += 1
    print(f"fix_cmake_exports: rewrote {changed} file(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
