"""Downstream navigation: ObjectNav and R2R-style episodes, the environment with R2R-CE's actions, metrics."""

from ego2map.nav.env import ACTIONS, NavEnv, NavTaskConfig, Observation
from ego2map.nav.episodes import Episode, generate_episodes, load_episodes, save_episodes
from ego2map.nav.instructions import Instruction, describe_path
from ego2map.nav.metrics import dtw, episode_metrics, summarize

__all__ = [
    "ACTIONS", "Episode", "Instruction", "NavEnv", "NavTaskConfig", "Observation", "describe_path", "dtw",
    "episode_metrics", "generate_episodes", "load_episodes", "save_episodes", "summarize",
]
