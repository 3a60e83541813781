"""This process's peak resident memory, on every platform the extension ships for.

``resource`` exists only on Unix, and its ``ru_maxrss`` is kilobytes on Linux but bytes on
macOS; Windows reports the peak working set through ``GetProcessMemoryInfo``.
"""

from __future__ import annotations

import ctypes
import sys

try:
    import resource
except ImportError:  # Windows
    resource = None


class _MemoryCounters(ctypes.Structure):
    _fields_ = [("cb", ctypes.c_ulong), ("PageFaultCount", ctypes.c_ulong),
                ("PeakWorkingSetSize", ctypes.c_size_t), ("WorkingSetSize", ctypes.c_size_t),
                ("QuotaPeakPagedPoolUsage", ctypes.c_size_t), ("QuotaPagedPoolUsage", ctypes.c_size_t),
                ("QuotaPeakNonPagedPoolUsage", ctypes.c_size_t), ("QuotaNonPagedPoolUsage", ctypes.c_size_t),
                ("PagefileUsage", ctypes.c_size_t), ("PeakPagefileUsage", ctypes.c_size_t)]


def _windows_peak_bytes() -> float:
    counters = _MemoryCounters()
    counters.cb = ctypes.sizeof(counters)
    process = ctypes.windll.kernel32.GetCurrentProcess()
    if not ctypes.windll.psapi.GetProcessMemoryInfo(process, ctypes.byref(counters), counters.cb):
        return 0.0
    return float(counters.PeakWorkingSetSize)


def peak_memory_mb() -> float:
    """Peak resident set of this process in MiB (0 where the platform does not say)."""
    if resource is not None:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / 2.0 ** 20 if sys.platform == "darwin" else peak / 1024.0
    if sys.platform == "win32":
        return _windows_peak_bytes() / 2.0 ** 20
    return 0.0
