"""Learning-agent building blocks: ensemble Q-network, ensemble statistics,
functional replay and the masked ensemble-DQN update (paper Sec. IV)."""

from rararl_jax.agent.dqn import (
    AgentState,
    init_agent,
    make_optimizer,
    masked_td_loss,
    maybe_sync_target,
    sync_target,
    update,
)
from rararl_jax.agent.ensemble import (
    RISK_AVERSE,
    RISK_SEEKING,
    action_values,
    bootstrap_heads,
    bootstrap_mask,
    draw_heads,
    epsilon_greedy,
    head_mean,
    head_variance,
    risk_adjusted,
)
from rararl_jax.agent.network import EnsembleQNetwork, MLPTorso, NatureTorso
from rararl_jax.agent.replay import Replay, ReplayState, Transition, make_replay

__all__ = [
    "AgentState", "init_agent", "make_optimizer", "masked_td_loss", "maybe_sync_target",
    "sync_target", "update", "RISK_AVERSE", "RISK_SEEKING", "action_values",
    "bootstrap_heads", "bootstrap_mask", "draw_heads", "epsilon_greedy", "head_mean", "head_variance",
    "risk_adjusted", "EnsembleQNetwork", "MLPTorso", "NatureTorso", "Replay",
    "ReplayState", "Transition", "make_replay",
]
