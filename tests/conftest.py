"""Test set-up: Zenith installed from its built zip into a private Blender user folder.

Kernel tests import ``kernels`` from the source tree and need no bpy; the
add-on tests use the ``zenith`` fixture, which builds the linux-x64 zip with
bin/build_extension.py and installs it with Blender's own extension
installer, exactly as a user would.
"""

import os
import subprocess
import sys
import tempfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
# Must be set before bpy is first imported anywhere in this process.
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="zenith-user-"))


SESSION_LIMIT_SECONDS = 1800  # the suite takes about 80 s here


def pytest_configure(config):
    config.addinivalue_line("markers", "cycles: compares against a Cycles bake (slow)")
    # A hang (a native thread pool's lost wake-up, say) prints every thread's stack and ends
    # the run, instead of holding CI until its own limit.
    import faulthandler

    faulthandler.dump_traceback_later(SESSION_LIMIT_SECONDS, exit=True)


@pytest.fixture(scope="session")
def zenith_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    result = subprocess.run([sys.executable, os.path.join(ROOT, "bin", "build_extension.py"),
                             "--platforms", "linux-x64", "--python", "311", "--output", str(out)],
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="session")
def zenith(zenith_zip):
    """The installed extension's package (bl_ext.user_default.zenith)."""
    import importlib

    import bpy

    bpy.ops.extensions.package_install_files(filepath=zenith_zip, repo="user_default",
                                             enable_on_install=True)
    return importlib.import_module("bl_ext.user_default.zenith")


@pytest.fixture
def empty_scene(zenith):
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene
