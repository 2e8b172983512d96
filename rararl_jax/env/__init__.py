"""The JAX driving simulator replacing TORCS (DESIGN.md section 3).

``make_env("michigan", obs_type="pixels")`` builds a brax-compatible
:class:`DrivingEnv`; wrap it in :class:`AutoReset` for training. See docs/env.md.
"""

from rararl_jax.env.car import ACTION_TABLE, NUM_ACTIONS, CarState, EnvParams
from rararl_jax.env.driving import (
    METRIC_KEYS,
    OBS_TYPES,
    STATE_OBS_LAYOUT,
    STATE_OBS_SIZE,
    AutoReset,
    DrivingEnv,
    EnvState,
    make_env,
    reward_terms,
)
from rararl_jax.env.render import VIEWS, Renderer
from rararl_jax.env.scripted import random_policy, scripted_driver, wall_seeker
from rararl_jax.env.track import TRACK_NAMES, Track, get_track, project

__all__ = [
    "ACTION_TABLE", "NUM_ACTIONS", "CarState", "EnvParams", "METRIC_KEYS", "OBS_TYPES",
    "STATE_OBS_LAYOUT", "STATE_OBS_SIZE", "AutoReset", "DrivingEnv", "EnvState", "make_env",
    "reward_terms", "VIEWS", "Renderer",
    "random_policy", "scripted_driver", "wall_seeker", "TRACK_NAMES", "Track", "get_track", "project",
]
