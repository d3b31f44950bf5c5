"""Fixed-loop design: cell description, candidate poses, checks, selection, loop files."""

from .cell import Cell, default_cell_path, load_cell
from .design import PlanResult, PlanSettings, plan_loop, settings_from_section
from .loop_file import Loop, LoopPose, load_loop, save_loop

__all__ = ["Cell", "Loop", "LoopPose", "PlanResult", "PlanSettings", "default_cell_path",
           "load_cell", "load_loop", "plan_loop", "save_loop", "settings_from_section"]
