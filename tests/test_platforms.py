"""The extension imports where Unix-only modules do not exist (Windows, where most artists work)."""

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
UNIX_ONLY = ("resource", "fcntl", "termios", "pwd", "grp", "posix_ipc")

IMPORT_EVERYTHING = f"""
import importlib, importlib.util, os, pkgutil, sys
for name in {UNIX_ONLY!r}:
    sys.modules[name] = None  # import fails as on Windows
import bpy
root = {ROOT!r}
spec = importlib.util.spec_from_file_location("zenith", os.path.join(root, "__init__.py"),
                                              submodule_search_locations=[root])
zenith = importlib.util.module_from_spec(spec)
sys.modules["zenith"] = zenith
spec.loader.exec_module(zenith)
count = 0
for part in ("kernels", "addon", "operators", "panels"):
    for info in pkgutil.walk_packages([os.path.join(root, part)], prefix=f"zenith.{{part}}."):
        importlib.import_module(info.name)
        count += 1
zenith.register()
from zenith.kernels.process import peak_memory_mb
print("imported", count, "modules; peak memory", peak_memory_mb())
"""


def test_every_module_imports_and_registers_without_unix_only_modules():
    """Every module of kernels/, addon/, operators/ and panels/ imports, and the extension
    registers, with resource, fcntl, termios, pwd and grp made unimportable; the memory
    figure then reads 0 on this Linux machine rather than failing."""
    run = subprocess.run([sys.executable, "-c", IMPORT_EVERYTHING], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    line = [l for l in run.stdout.splitlines() if l.startswith("imported")][-1]
    assert int(line.split()[1]) > 30, line
    assert line.endswith("peak memory 0.0"), line


def test_peak_memory_is_megabytes_on_this_machine():
    """ru_maxrss is kilobytes on Linux: a process holding a 200 MB array peaks above 200 MB."""
    import numpy as np

    from kernels.process import peak_memory_mb

    block = np.ones(200 * 2 ** 20 // 8)
    assert 200 < peak_memory_mb() < 200 + 24 * 1024
    del block
