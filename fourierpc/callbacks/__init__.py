"""Lightning callbacks.

[`RolloutCallback`][fourierpc.callbacks.RolloutCallback] evaluates the EMA policy in simulation during
training and writes per-episode results, metrics and an episode animation;
[`PreemptionCheckpoint`][fourierpc.callbacks.PreemptionCheckpoint] saves a checkpoint when a scheduler
sends SIGTERM and makes resuming exact; [`LineProgress`][fourierpc.callbacks.LineProgress] is the progress bar
for logs (plain lines) that ``fourierpc fit`` uses when stdout is no terminal.
"""

from fourierpc.callbacks.preemption import PreemptionCheckpoint
from fourierpc.callbacks.progress import LineProgress
from fourierpc.callbacks.rollout import RolloutCallback, save_episode_animation

__all__ = ["LineProgress", "PreemptionCheckpoint", "RolloutCallback", "save_episode_animation"]
