"""Step 1, thread A: the goal scene from the prompt (3-DoF) or prompt plus line map (6-DoF)."""

from paca.goal.generate import GoalResult, generate_goal, goal_program
from paca.goal.lines import LineMap, hough_line_map

__all__ = ["GoalResult", "LineMap", "generate_goal", "goal_program", "hough_line_map"]
