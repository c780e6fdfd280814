"""Import Open3D after making libusb-1.0 loadable: Open3D links it, and a fresh machine may lack it.

The ``libusb-package`` wheel ships ``libusb-1.0.so``; loading it RTLD_GLOBAL before Open3D's first
import satisfies the dynamic linker without root or LD_LIBRARY_PATH. Import ``o3d`` from here.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)


def _preload_libusb() -> None:
    if ctypes.util.find_library("usb-1.0"):
        return  # the system has it
    try:
        import libusb_package
    except ImportError:  # pragma: no cover - it is a declared dependency
        log.warning("libusb-package is not installed; importing open3d may fail")
        return
    path = libusb_package.get_library_path()
    if path is None:  # pragma: no cover
        log.warning("libusb-package ships no library for this platform")
        return
    ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


_preload_libusb()

import open3d as o3d  # noqa: E402

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

__all__ = ["o3d"]
