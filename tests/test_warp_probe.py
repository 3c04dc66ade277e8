"""MJX's probe for the optional Warp backend prints nothing through textile_mjx; errors still do."""

import importlib.abc
import os
import subprocess
import sys

import pytest

from textile_mjx import _warp_probe

PROBE = "Failed to import warp: No module named 'warp'\n"


def _python(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def test_cli_help_and_mjx_import_print_no_warp_line():
    for args in (["-m", "textile_mjx", "--help"],
                 ["-c", "import textile_mjx.envs; from mujoco import mjx; print(mjx.__name__)"]):
        out = _python(*args)
        assert out.returncode == 0, out.stderr
        assert "warp" not in (out.stdout + out.stderr).lower()


def test_a_warp_that_fails_to_load_still_says_so(tmp_path):
    (tmp_path / "warp").mkdir()
    (tmp_path / "warp" / "__init__.py").write_text("raise ImportError('broken warp')\n")
    out = _python("-c", "import textile_mjx.envs", env={"PYTHONPATH": str(tmp_path)})
    assert out.returncode == 0, out.stderr
    assert "Failed to import warp: broken warp" in out.stdout


def test_only_the_probe_lines_go_and_exceptions_pass_through(capsys):
    class Loader(importlib.abc.Loader):
        def create_module(self, spec):
            return None

        def exec_module(self, module):
            print(PROBE + "Failed to import mujoco_warp: No module named 'warp'\nkept", end="")
            raise ImportError("No module named 'textile_mjx_missing'")

    with pytest.raises(ImportError, match="textile_mjx_missing"):
        _warp_probe._QuietLoader(Loader()).exec_module(None)
    assert capsys.readouterr().out == "kept"
    out = _python("-c", "import textile_mjx.envs; import textile_mjx.no_such_module")
    assert out.returncode != 0 and "No module named 'textile_mjx.no_such_module'" in out.stderr
