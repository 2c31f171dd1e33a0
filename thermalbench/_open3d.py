"""Import open3d on machines without a system libusb.

The open3d wheels link against ``libusb-1.0.so.0``, which a bare machine lacks. The
``libusb-package`` wheel ships that library; loading it with ``RTLD_GLOBAL`` before the
first ``import open3d`` satisfies the dependency without any system package.
"""

from __future__ import annotations

import ctypes
import functools
from types import ModuleType


@functools.cache
def open3d() -> ModuleType:
    """Return the imported ``open3d`` module, preloading libusb when the system lacks it."""
    try:
        import open3d as o3d
    except ImportError as exc:
        if "libusb" not in str(exc):
            raise
        import libusb_package

        path = libusb_package.get_library_path()
        if path is None:
            raise
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
        import open3d as o3d
    return o3d
