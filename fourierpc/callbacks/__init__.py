"""Lightning callbacks.

[`RolloutCallback`][fourierpc.callbacks.RolloutCallback] evaluates the EMA policy in simulation during
training and writes per-episode results, metrics and an episode animation;
[`PreemptionCheckpoint`][fourierpc.callbacks.PreemptionCheckpoint] saves a checkpoint when a scheduler
sends SIGTERM and makes resuming exact; [`LineProgress`][fourierpc.callbacks.LineProgress] is the progress bar
for logs (plain lines) that ``fourierpc fit`` uses when stdout is no terminal;
[`StageTimes`][fourierpc.callbacks.StageTimes] prints how long each stage of a fit took when it ends.
"""

from fourierpc.callbacks.preemption import PreemptionCheckpoint
from fourierpc.callbacks.progress import LineProgress
from fourierpc.callbacks.rollout import RolloutCallback, save_episode_animation
from fourierpc.callbacks.stage_times import StageTimes, format_stage_times

__all__ = [
    "LineProgress",
    "PreemptionCheckpoint",
    "RolloutCallback",
    "StageTimes",
    "format_stage_times",
    "save_episode_animation",
]
