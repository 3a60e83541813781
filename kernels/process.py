"""This process's peak resident memory, on every platform the extension ships for.

``resource`` exists only on Unix, and its ``ru_maxrss`` is kilobytes on Linux but bytes on
macOS; Windows reports the peak working set through ``GetProcessMemoryInfo``.
"""

from __future__ import annotations

import ctypes
import os
import sys
import threading
import weakref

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


def resident_memory_mb() -> float:
    """This process's resident set now in MiB, from /proc (Linux), else its peak so far."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * _PAGE / 2.0 ** 20
    except OSError:
        return peak_memory_mb()


try:
    _PAGE = os.sysconf("SC_PAGE_SIZE")
except (AttributeError, ValueError, OSError):  # Windows has no sysconf
    _PAGE = 4096


class MemoryWatch:
    """The highest resident memory seen in each named phase: a thread samples it every
    ``interval`` seconds while a phase is set (``phase``), so a peak inside a phase is seen.  The
    thread ends with ``stop`` or when the watch is no longer referenced (a bake that failed)."""

    def __init__(self, interval: float = 0.05):
        self.interval, self.peaks, self._name = interval, {}, None
        self._stop = threading.Event()
        threading.Thread(target=MemoryWatch._sample, args=(weakref.ref(self), self._stop, interval),
                         daemon=True).start()

    def _note(self):
        name = self._name
        if name is not None:
            self.peaks[name] = max(self.peaks.get(name, 0.0), resident_memory_mb())

    @staticmethod
    def _sample(watch, stop, interval):
        while not stop.wait(interval):
            alive = watch()
            if alive is None:
                return
            alive._note()
            del alive

    def phase(self, name):
        """``name`` (None: none) is the phase the samples count for from now."""
        self._note()
        self._name = name
        self._note()

    def stop(self) -> dict:
        """Stop sampling; {phase: peak MiB}."""
        self.phase(None)
        self._stop.set()
        return dict(self.peaks)
