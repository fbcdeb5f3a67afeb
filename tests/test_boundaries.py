"""Package boundaries (README "Layout", docs/ARCHITECTURE.md): the planner runs without mujoco,
torch or the simulator."""

import subprocess
import sys


def _modules_after_import(module: str) -> set[str]:
    code = f"import sys, {module}; print(','.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return set(out.stdout.strip().split(","))


def test_wolf_planner_imports_no_mujoco_torch_or_sim():
    loaded = _modules_after_import("wolf_planner")
    assert (
        not {"mujoco", "torch", "wolf_sim", "wolf_model", "hardware", "wolf_view", "rerun"} & loaded
    )


def test_wolf_model_imports_no_other_project_package():
    loaded = _modules_after_import("wolf_model")
    assert not {"mujoco", "wolf_sim", "wolf_planner", "hardware"} & loaded


def test_cli_help_lists_subcommands():
    out = subprocess.run(
        [sys.executable, "-m", "wolf_cli.main", "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0
    assert "WOLF" in out.stdout
