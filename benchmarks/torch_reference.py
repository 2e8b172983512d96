"""A conventional Python-loop PyTorch + NumPy implementation of the RARARL trainer.

The reference that ``benchmarks/train_speed.py`` measures ``rararl_jax.train``
against: the same algorithm and sizes as one ``make_train(config)`` iteration
(DESIGN.md Secs. 4-5), written the way a PyTorch DQN usually is:

* a Python ``for`` loop over iterations (all N envs step once per iteration);
* the env is the project's JAX env, ``AutoReset(build_env(config))``, its
  single-env ``step`` jitted and called once per env per step from Python
  with ``jax.device_get`` of the result (a gymnasium ``SyncVectorEnv``-style
  loop over N envs; no numpy port of the simulator);
* a NumPy replay storing every frame once (per-env uint8 ring for pixels,
  float32 for states) plus action, reward, terminated, truncated, actor id and
  ``first`` per step; stacks and the multi-step target across the other
  agent's turn are gathered at sample time, with the same validity rules as
  ``rararl_jax.agent.replay`` (own steps only, span ends at the next own
  action or at an episode end, termination cuts, truncation bootstraps, no
  overwritten frames); uniform over valid slots, with replacement, found by
  rejection sampling among the agent's own slots. (This is the layout
  ``rararl_jax`` had before each agent got its own ring of
  ``replay_capacity`` transitions: one ring of ``replay_capacity`` steps
  shared by both agents; kept as the speed reference it was measured as);
* torch ensemble Q-networks (Nature-DQN torso in channels_last, or the MLP
  torso, then Dense ``hidden`` and one Dense(k * 9) for the k heads) for the
  protagonist and the adversary; acting under ``torch.no_grad`` on the
  episode's drawn head, protagonist Q - lambda Var, adversary Q + lambda Var,
  epsilon-greedy with the same linear schedules (the adversary's on its own
  clock from xi, ``train.adversary_eps_begin/finish``);
* each iteration, when due, ``max(1, N // train_every)`` batch updates per
  learning agent (Poisson(rate) [B, k] counts times a random subset of
  ``heads_per_update`` heads, Huber TD loss with per-head targets normalised
  by the mask sum, Adam), and a hard target sync every ``target_period`` env
  steps; the turn schedule Xi (xi, m, n) counted per env as the trainer does.

The network forward for acting is always computed for all N envs (even where
epsilon explores), as the JAX trainer does.
"""

from __future__ import annotations

import math
import time
from typing import Any

import jax
import numpy as np
import torch
import torch.nn as tnn
import torch.nn.functional as F

import rararl_jax
from rararl_jax.config import Config
from rararl_jax.env import NUM_ACTIONS, AutoReset
from rararl_jax.build import build_env

PROTAGONIST, ADVERSARY, NO_ACTOR = 0, 1, -1


class QNet(tnn.Module):
    """Nature-DQN (uint8 NHWC in, channels_last) or MLP torso, Dense hidden, k heads."""

    def __init__(self, pixels: bool, in_dim: int, k: int, hidden: int, mlp: tuple[int, ...]):
        super().__init__()
        self.pixels, self.k = pixels, k
        if pixels:
            self.torso = tnn.Sequential(
                tnn.Conv2d(in_dim, 32, 8, 4), tnn.ReLU(), tnn.Conv2d(32, 64, 4, 2), tnn.ReLU(),
                tnn.Conv2d(64, 64, 3, 1), tnn.ReLU(), tnn.Flatten())
            feat = 3136
        else:
            layers, d = [], in_dim
            for f in mlp:
                layers += [tnn.Linear(d, f), tnn.ReLU()]
                d = f
            self.torso = tnn.Sequential(*layers)
            feat = d
        self.shared = tnn.Linear(feat, hidden)
        self.heads = tnn.Linear(hidden, k * NUM_ACTIONS)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: uint8 [B, 84, 84, C] (pixels) or float32 [B, D]. Returns [B, k, A]."""
        if self.pixels:
            # NHWC -> NCHW view: already channels_last in memory, no copy.
            x = x.permute(0, 3, 1, 2).float().div_(255.0)
        h = F.relu(self.shared(self.torso(x)))
        return self.heads(h).view(-1, self.k, NUM_ACTIONS)


class NumpyReplay:
    """Frames stored once per env ring slot; stacks and n-step targets at sample time."""

    def __init__(self, n, capacity, frame_shape, frame_dtype, stack, horizon, gamma, batch):
        self.n, self.L = n, capacity // n
        self.fs, self.S, self.H, self.gamma, self.B = tuple(frame_shape), stack, horizon, gamma, batch
        L = self.L
        self.frames = np.zeros((n, L) + self.fs, frame_dtype)
        self.action = np.zeros((n, L), np.int64)
        self.reward = np.zeros((n, L), np.float32)
        self.term = np.zeros((n, L), bool)
        self.trunc = np.zeros((n, L), bool)
        self.actor = np.full((n, L), NO_ACTOR, np.int8)
        self.first = np.zeros((n, L), bool)
        self.pos = self.count = 0
        self.powers = (gamma ** np.arange(horizon)).astype(np.float32)

    def add(self, frame, action, reward, term, trunc, actor, first):
        p = self.pos
        self.frames[:, p] = frame
        self.action[:, p], self.reward[:, p] = action, reward
        self.term[:, p], self.trunc[:, p] = term, trunc
        self.actor[:, p], self.first[:, p] = actor, first
        self.pos, self.count = (p + 1) % self.L, min(self.count + 1, self.L)

    def _check(self, env, slot, agent):
        L, H = self.L, self.H
        age = (self.pos - 1 - slot) % L
        ok = (age >= H) & (age < self.count)
        win = (slot[:, None] + np.arange(H + 1)[None, :]) % L
        e = env[:, None]
        term_w = self.term[e, win]
        end_w = term_w | self.trunc[e, win]
        own_w = self.actor[e, win] == agent
        stop = end_w[:, :-1] | own_w[:, 1:]
        ok &= stop.any(axis=1)
        reading = np.ones_like(ok)
        for o in range(1, self.S):  # frame t-o is read unless an episode starts in t-o+1..t
            reading &= ~self.first[env, (slot - (o - 1)) % L]
            ok &= ~reading | (age + o < self.count)
        return ok, win, stop, term_w

    def _stack(self, env, slot):
        S, L = self.S, self.L
        back = (slot[:, None] - np.arange(S)[None, :]) % L
        fb = self.first[env[:, None], back]
        f = np.where(fb.any(axis=1), fb.argmax(axis=1), S)
        offs = np.minimum(np.arange(S - 1, -1, -1)[None, :], f[:, None])
        fr = self.frames[env[:, None], (slot[:, None] - offs) % L]  # [B, S, *fs]
        fr = np.moveaxis(fr, 1, -2)
        return np.ascontiguousarray(fr.reshape(fr.shape[:-2] + (S * self.fs[-1],)))

    def sample(self, agent: int, rng: np.random.Generator):
        """A batch for ``agent`` (dict of numpy arrays), or None if < batch valid slots."""
        own = np.flatnonzero(self.actor.reshape(-1) == agent)
        if own.size == 0:
            return None
        B = self.B
        if own.size <= 4 * B:  # few candidates: check them all (exact can_sample)
            ok, *_ = self._check(own // self.L, own % self.L, agent)
            valid = own[ok]
            if valid.size < B:
                return None
            flat = valid[rng.integers(0, valid.size, B)]
        else:  # rejection sampling: uniform over own slots, keep valid ones
            picked = []
            for _ in range(50):
                cand = own[rng.integers(0, own.size, 2 * B)]
                ok, *_ = self._check(cand // self.L, cand % self.L, agent)
                picked.append(cand[ok])
                if sum(p.size for p in picked) >= B:
                    break
            flat = np.concatenate(picked)[:B]
            if flat.size < B:
                return None
        env, slot = flat // self.L, flat % self.L
        _, win, stop, term_w = self._check(env, slot, agent)
        H = self.H
        d_end = np.where(stop.any(axis=1), stop.argmax(axis=1) + 1, H)
        in_span = np.arange(1, H + 1)[None, :] <= d_end[:, None]
        sign = -1.0 if agent == ADVERSARY else 1.0
        r_w = self.reward[env[:, None], win[:, :-1]]
        ret = sign * np.where(in_span, r_w * self.powers[None, :], 0.0).sum(axis=1)
        done = (in_span & term_w[:, :-1]).any(axis=1)
        discount = np.where(done, 0.0, self.gamma ** d_end.astype(np.float32))
        return dict(obs=self._stack(env, slot), action=self.action[env, slot],
                    ret=ret.astype(np.float32), discount=discount.astype(np.float32),
                    next_obs=self._stack(env, (slot + d_end) % self.L))


class TorchAgent:
    """Online/target ensemble nets, Adam, risk term, bootstrap-mask settings."""

    def __init__(self, cfg_agent, pixels, in_dim, sign, lam, rate):
        mk = lambda: QNet(pixels, in_dim, cfg_agent.num_heads, cfg_agent.hidden,  # noqa: E731
                          tuple(cfg_agent.mlp_features))
        self.net, self.tgt = mk(), mk()
        if pixels:
            self.net = self.net.to(memory_format=torch.channels_last)
            self.tgt = self.tgt.to(memory_format=torch.channels_last)
        self.tgt.load_state_dict(self.net.state_dict())
        for p in self.tgt.parameters():
            p.requires_grad_(False)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg_agent.learning_rate, eps=1e-8)
        self.k, self.hpu = cfg_agent.num_heads, cfg_agent.heads_per_update
        self.sign, self.lam, self.rate = sign, lam, rate
        self.updates = 0

    def act(self, obs_t, heads, eps, rng):
        with torch.no_grad():
            q = self.net(obs_t)  # [N, k, A]
            var = q.var(dim=1, unbiased=False)
            drawn = q[torch.arange(q.shape[0]), torch.from_numpy(heads)]
            greedy = (drawn + self.sign * self.lam * var).argmax(dim=1).numpy()
        n = greedy.shape[0]
        rand = rng.integers(0, NUM_ACTIONS, n)
        return np.where(rng.random(n) < eps, rand, greedy)

    def mask(self, b, rng):
        if self.k == 1:
            return torch.ones(b, 1)
        counts = rng.poisson(self.rate, (b, self.k)).astype(np.float32)
        if self.hpu < self.k:
            keep = np.zeros(self.k, np.float32)
            keep[rng.permutation(self.k)[: self.hpu]] = 1.0
            counts *= keep[None, :]
        return torch.from_numpy(counts)

    def update(self, batch, rng):
        obs, nxt = torch.from_numpy(batch["obs"]), torch.from_numpy(batch["next_obs"])
        act = torch.from_numpy(batch["action"])
        ret, disc = torch.from_numpy(batch["ret"]), torch.from_numpy(batch["discount"])
        b = act.shape[0]
        mask = self.mask(b, rng)
        with torch.no_grad():
            y = ret[:, None] + disc[:, None] * self.tgt(nxt).max(dim=2).values  # [B, k]
        q = self.net(obs).gather(2, act[:, None, None].expand(b, self.k, 1))[..., 0]
        per = F.huber_loss(q, y, reduction="none", delta=1.0)
        loss = (mask * per).sum() / mask.sum().clamp(min=1.0)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.updates += 1
        return float(loss.detach())

    def sync(self):
        self.tgt.load_state_dict(self.net.state_dict())


def _linear_eps(step, t, prefix: str = "") -> float:
    begin, finish = getattr(t, f"{prefix}eps_begin"), getattr(t, f"{prefix}eps_finish")
    frac = min(max((step - begin) / max(finish - begin, 1), 0.0), 1.0)
    return t.eps_start + frac * (t.eps_end - t.eps_start)


class TorchTrainer:
    """The reference loop; ``run(steps)`` trains for ``steps`` env steps (summed over envs)."""

    def __init__(self, config: Config, seed: int = 0, threads: int = 2):
        torch.set_num_threads(threads)
        torch.manual_seed(seed)
        self.cfg = cfg = config
        self.rng = np.random.default_rng(seed)
        self.n = n = cfg.env.num_envs
        self.pixels = cfg.env.obs_type == "pixels"
        env = AutoReset(build_env(cfg))
        if self.pixels:
            env.env.renderer  # build the renderer outside any trace (see train_speed.py)
        self._reset, self._step = rararl_jax.jit(env.reset), rararl_jax.jit(env.step)
        keys = jax.random.split(jax.random.key(seed), n)
        self.states = [self._reset(k) for k in keys]
        got = [self._fetch(s) for s in self.states]
        self.obs = np.stack([g[0] for g in got])
        self.done = np.zeros(n, bool)
        self.first = np.ones(n, bool)
        fshape = self.obs.shape[1:-1] + (3,) if self.pixels else self.obs.shape[1:]
        self.stack = 4 if self.pixels else 1
        t = cfg.train
        self.replay = NumpyReplay(n, t.replay_capacity, fshape, self.obs.dtype, self.stack,
                                  cfg.horizon, t.gamma, t.batch_size)
        in_dim = self.obs.shape[-1]
        self.prot = TorchAgent(cfg.protagonist, self.pixels, in_dim, -1.0,
                               cfg.protagonist.risk_lambda, cfg.protagonist.mask_rate)
        self.learn_adv = cfg.learns_adversary
        self.adv = TorchAgent(cfg.adversary, self.pixels, in_dim, +1.0,
                              cfg.adversary.risk_lambda, cfg.adversary.mask_rate)
        self.heads = np.stack([self.rng.integers(0, cfg.protagonist.num_heads, n),
                               self.rng.integers(0, cfg.adversary.num_heads, n)], axis=1)
        self.env_steps = self.iterations = 0
        self.updates_per_iter = max(1, n // t.train_every)
        self.update_period = max(1, t.train_every // n)
        self.times = {"env": 0.0, "act": 0.0, "replay": 0.0, "update": 0.0, "other": 0.0}
        self.ep_return = np.zeros(n)
        self.episodes = 0

    def _fetch(self, s):
        return jax.device_get((s.obs, s.reward, s.done, s.info["terminated"],
                               s.info["truncated"], s.info["first"]))

    def _frame(self, obs):
        return obs[..., -3:] if self.pixels else obs

    def _actor(self) -> int:
        s = self.cfg.schedule
        if not self.learn_adv or self.iterations < s.xi // self.n:
            return PROTAGONIST
        return PROTAGONIST if (self.iterations - s.xi // self.n) % (s.m + s.n) < s.m else ADVERSARY

    def _obs_tensor(self):
        return torch.from_numpy(self.obs)

    def iteration(self):
        cfg, t, n, rng = self.cfg, self.cfg.train, self.n, self.rng
        tm = self.times
        t0 = time.perf_counter()
        actor = self._actor()
        if actor == ADVERSARY:
            actions = self.adv.act(self._obs_tensor(), self.heads[:, 1],
                                   _linear_eps(self.env_steps - cfg.schedule.xi, t, "adversary_"), rng)
        else:
            actions = self.prot.act(self._obs_tensor(), self.heads[:, 0],
                                    _linear_eps(self.env_steps, t), rng)
        actors = np.where(self.done, NO_ACTOR, actor)
        t1 = time.perf_counter()
        out = []
        for i in range(n):  # conventional vector env: one jitted single-env step per env
            self.states[i] = self._step(self.states[i], int(actions[i]))
            out.append(self._fetch(self.states[i]))
        obs = np.stack([o[0] for o in out])
        reward = np.array([o[1] for o in out], np.float32)
        done = np.array([o[2] for o in out]) > 0
        term = np.array([o[3] for o in out]) > 0
        trunc = np.array([o[4] for o in out]) > 0
        first = np.array([o[5] for o in out]) > 0
        t2 = time.perf_counter()
        self.replay.add(self._frame(self.obs), actions, reward, term, trunc, actors, self.first)
        fresh = np.stack([rng.integers(0, cfg.protagonist.num_heads, n),
                          rng.integers(0, cfg.adversary.num_heads, n)], axis=1)
        self.heads = np.where(first[:, None], fresh, self.heads)
        self.ep_return += np.where(actors != NO_ACTOR, reward, 0.0)
        self.episodes += int(done.sum())
        self.ep_return[done] = 0.0
        self.obs, self.done, self.first = obs, done, first
        t3 = time.perf_counter()
        u_before, r_before = tm["update"], tm["replay"]
        steps_after = self.env_steps + n
        if steps_after >= t.learning_starts and self.iterations % self.update_period == 0:
            agents = [(PROTAGONIST, self.prot)] + ([(ADVERSARY, self.adv)] if self.learn_adv else [])
            for agent_id, agent in agents:
                for _ in range(self.updates_per_iter):
                    ts = time.perf_counter()
                    batch = self.replay.sample(agent_id, rng)
                    tm["replay"] += time.perf_counter() - ts
                    if batch is None:
                        break
                    ts = time.perf_counter()
                    agent.update(batch, rng)
                    tm["update"] += time.perf_counter() - ts
        if steps_after // t.target_period > self.env_steps // t.target_period:
            self.prot.sync()
            if self.learn_adv:
                self.adv.sync()
        self.env_steps, self.iterations = steps_after, self.iterations + 1
        t4 = time.perf_counter()
        tm["act"] += t1 - t0
        tm["env"] += t2 - t1
        tm["replay"] += t3 - t2  # the add; sampling and updates are counted in the loop above
        tm["other"] += (t4 - t3) - (tm["update"] - u_before) - (tm["replay"] - r_before - (t3 - t2))

    def run(self, steps: int) -> dict[str, Any]:
        """Train for at least ``steps`` env steps; returns seconds, steps and update counts."""
        iters = math.ceil(steps / self.n)
        u0 = (self.prot.updates, self.adv.updates)
        self.times = {k: 0.0 for k in self.times}
        t0 = time.perf_counter()
        for _ in range(iters):
            self.iteration()
        dt = time.perf_counter() - t0
        return {"seconds": dt, "steps": iters * self.n, "times": dict(self.times),
                "protagonist_updates": self.prot.updates - u0[0],
                "adversary_updates": self.adv.updates - u0[1]}
