"""PPO with parameter sharing in a fleet: every robot's decisions are samples of one policy.

The robots of a fleet share one ``LLMEndpoint`` and decide at different wall-clock instants, so
gymnasium's lockstep ``step`` does not fit. ``FleetPPOTrainer`` drives ``num_envs`` fleet
worlds itself, each through a ``sim.driver.WorldDriver`` (every robot decides externally),
in waves:

1. each world runs until some robot asks for a decision (the world pauses right after the
   SimPy step that asked, as in the single-robot adapter);
2. the waiting decisions of *all* worlds go through ONE policy forward (masked sampling as in
   ``PPOTrainer``) and are answered (``Event.succeed``);
3. repeat until every world has completed its share of the rollout.

Trajectories are per robot. A robot's transition is (obs, mask, action, logp, value) at its
decision and, when the robot next asks for a decision (or its episode ends), the reward of
that decision step (``agent.last_info["reward"]``: everything the step cost the robot: queue
wait, LLM time, execution, failure, success), its ``dt``, tokens and terminated/truncated.
Other robots' events in between belong to *their* trajectories. GAE (``compute_gae``, one
robot trajectory at a time; ``gamma ** dt`` with ``per_second_discount``) runs over each
robot's own transitions; the PPO update (``ppo_loss``, the same ``PPOConfig``, the same
diagnostics, the dual step of constrained PPO) is the one of ``PPOTrainer``.

Batched and sequential decisions. A world paused at a request runs nothing until it is
answered, so its events do not depend on how decisions are grouped into forwards: the
sequential reference (``batch_decisions=False``) answers the same waves one forward per
decision, in the same order, and draws the same sampling noise (``RolloutSampler`` draws
row by row): the same worlds and transitions (tests/rl/test_fleet.py checks it). Robots that
decide at the same instant go on in request order, each after the events already due then
(see ``sim.driver``), which is not the order of inline deciders in ``World.run``.

Rollout cut. A rollout has ``n_steps`` completed transitions per world (``num_envs * n_steps``
in all, the batch of ``PPOTrainer``; a few more when several robots complete between two
requests). A world is frozen (no simulated time passes) at the first request that finds its
share complete. A robot then is either pending (its next observation is known: its
trajectory is bootstrapped with V(that observation); the request is answered in the next
rollout), finished (its last transition ended its episode), or in the middle
of a step it decided earlier. Such an *open* decision is bootstrapped the same way (V of its
observation) and carried into the next rollout, where it completes; its log-probability and
value are then re-evaluated by the current policy (the policy PPO's ratio is anchored on),
while its action was sampled by the previous one: at most ``robots - 1`` of the
``n_steps * robots``-ish transitions of a world, a small off-policy fraction. With one robot
per world there is never an open decision at the cut and the trainer reproduces
``PPOTrainer`` on ``OrchestrationEnv`` exactly (same seed: same parameters, up to floating
point; bit-identical on one thread in practice).

Seeding: as ``PPOTrainer``: ``torch.manual_seed(seed)`` (network init), a torch generator
(shuffles), a numpy generator drawing one seed per world reset, turned into the episode's
``SeedSequence`` as ``OrchestrationEnv.reset(seed=...)`` does (split ``train``), and a numpy
generator for action sampling (``RolloutSampler``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from gymnasium.utils import seeding

from ..sim.config import WorldConfig
from ..sim.driver import ExternalDecider, WorldDriver
from ..sim.rng import SPLITS
from ..sim.tokens import COST_UNIT_TOKENS
from .env import episode_end, time_is_observed
from .fast import RolloutSampler
from .fleet_batch import FleetBatch, Transition, fleet_gae
from .networks import HistorySpec, OrchestrationPolicy, set_think_prior
from .ppo import PPOConfig, make_optimizer
from .rollout import EpisodeStats
from .trainer import PPOLoop

__all__ = ["FleetPPOTrainer", "FleetBatch", "fleet_gae", "episode_seed_for"]


def episode_seed_for(split_id: int, seed: int) -> np.random.SeedSequence:
    """The episode seed ``OrchestrationEnv.reset(seed=seed)`` uses (gymnasium seeding)."""
    rng, _ = seeding.np_random(int(seed))
    return np.random.SeedSequence([split_id, int(rng.integers(0, 2**63))])


class _Slot:
    """A robot of a world: what it waits for."""

    __slots__ = ("waiting", "obs", "mask", "open", "finished")

    def __init__(self) -> None:
        self.waiting = False  # its request is pending and recorded (obs, mask)
        self.obs: np.ndarray | None = None  # observation of the pending or open decision
        self.mask: np.ndarray | None = None
        self.open: Transition | None = None  # answered decision whose step has not completed yet
        self.finished = False


class _FleetWorld:
    """One fleet world of the trainer: its driver, its robots' slots, its rollout quota."""

    def __init__(self, trainer: FleetPPOTrainer, index: int) -> None:
        self.trainer = trainer
        self.index = index
        self.cfg = trainer.world_cfgs[index % len(trainer.world_cfgs)]
        self.time_observed = time_is_observed(self.cfg)
        self.R = self.cfg.robots
        self.offset = sum(trainer.world_cfgs[i % len(trainer.world_cfgs)].robots for i in range(index))
        self.driver: WorldDriver | None = None
        self.slots = [_Slot() for _ in range(self.R)]
        self.completions = 0
        self.cut = False
        self.episode_seed: np.random.SeedSequence | None = None

    # -- lifecycle ------------------------------------------------------------------------

    def reset(self) -> None:
        tr = self.trainer
        s = int(tr.seed_rng.integers(0, 2**32))
        self.episode_seed = episode_seed_for(tr.split_id, s)
        self.driver = WorldDriver(self.cfg, self.episode_seed, record_steps=tr.record_steps)
        self.slots = [_Slot() for _ in range(self.R)]
        tr.worlds_started += 1

    # -- driving ----------------------------------------------------------------------------

    def pending(self) -> list[tuple[ExternalDecider, _Slot]]:
        """The robots waiting for an answer (request order) and their slots."""
        return [(w, self.slots[w.robot]) for w in self.driver.pending]

    def advance(self) -> None:
        """Run to the next requests, recording the steps they complete; cut at the quota.

        An episode that ends is followed at once by the next one (as ``PPOTrainer``'s pool
        resets), run to its first requests: a world is always paused at a request, also at
        the cut, where the requests wait for the next rollout.
        """
        while True:
            waiting = self.driver.advance()
            self._record(waiting)
            if waiting:
                if self.completions >= self.trainer.config.n_steps:
                    self.cut = True
                return
            self.driver.records()
            self.reset()

    def _record(self, waiting: list[ExternalDecider]) -> None:
        """Complete the steps of the robots that finished or ask again; note new requests."""
        drv = self.driver
        for r, slot in enumerate(self.slots):
            if not slot.finished and drv.agents[r].finished.triggered:
                self._finish(r, slot)
        for w in waiting:
            slot = self.slots[w.robot]
            if slot.waiting:  # recorded at an earlier pause (a cut)
                continue
            slot.waiting = True
            ctx = w.ctx
            slot.obs = ctx.obs()
            slot.mask = np.array(ctx.feasible, dtype=bool)
            if slot.open is not None:  # this request completes the robot's previous step
                self._complete(slot.open, drv.agents[w.robot].last_info, False, False)
                slot.open = None

    def _finish(self, r: int, slot: _Slot) -> None:
        """Robot ``r``'s episode ended: its last step completes; its episode statistics."""
        agent = self.driver.agents[r]
        slot.finished = True
        rec = agent.rec
        tr_, slot.open = slot.open, None
        if tr_ is not None:
            term, trunc = episode_end(rec, self.time_observed)
            self._complete(tr_, agent.last_info, term, trunc)
            if trunc:
                tr_.final_obs = agent.observation()
                self.trainer._finals.append(tr_)
        tokens = float(rec.tokens)
        self.trainer._finished.append(EpisodeStats(
            ret=float(rec.return_), length=int(rec.steps), success=float(rec.success),
            tokens=tokens, cost=tokens / COST_UNIT_TOKENS))

    def _complete(self, t: Transition, li: dict, terminated: bool, truncated: bool) -> None:
        t.reward = li["reward"]
        t.cost = li["tokens"] / COST_UNIT_TOKENS
        t.dt = li["dt"]
        t.terminated = terminated
        t.truncated = truncated
        t.done = True
        self.completions += 1


class FleetPPOTrainer(PPOLoop):
    """PPO / constrained PPO with one shared policy over every robot of ``num_envs`` fleets.

    ``world`` is the fleet's ``WorldConfig`` (``world.robots`` robots sharing one endpoint;
    one robot works too), or a list of them with the same observation features (a training
    mixture, e.g. several latency levels or fleet sizes: world ``i`` is ``world[i % len]``).
    ``config`` is a ``PPOConfig``: ``num_envs`` worlds, ``n_steps``
    completed decisions per world per rollout, everything else as in ``PPOTrainer``.
    ``callback(diag)`` gets the diagnostics of ``PPOTrainer`` after every update (episode
    statistics are per robot episode); returning False stops training. ``batch_decisions=False``
    is the sequential reference (one forward per decision, for tests). ``record_steps`` keeps
    ``StepRecord``s on the worlds' agents. ``split`` is the seed split of the episodes.
    """

    def __init__(
        self,
        world: WorldConfig,
        config: PPOConfig,
        callback: Callable[[dict[str, float]], bool | None] | None = None,
        history: HistorySpec | Any | None = None,
        policy: OrchestrationPolicy | None = None,
        *,
        split: str = "train",
        batch_decisions: bool = True,
        record_steps: bool = False,
    ) -> None:
        cfg = self.config = config
        self.callback = callback
        if split not in SPLITS:
            raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
        cfgs = list(world) if isinstance(world, (list, tuple)) else [world]
        if not cfgs:
            raise ValueError("need at least one WorldConfig")
        names = cfgs[0].feature_names()
        if any(c.feature_names() != names for c in cfgs[1:]):
            raise ValueError("every WorldConfig of a mixture must have the same observation features")
        self.world_cfgs = cfgs
        self.world_cfg = cfgs[0]
        self.split_id = SPLITS[split]
        self.batch_decisions = batch_decisions
        self.record_steps = record_steps
        self.robots = int(self.world_cfg.robots)
        self.feature_names: list[str] = names
        self.obs_dim = len(self.feature_names)

        # Seeding, in PPOTrainer's order.
        torch.manual_seed(cfg.seed)
        self.torch_gen = torch.Generator().manual_seed(cfg.seed)
        self.seed_rng = np.random.default_rng(cfg.seed)
        self.action_rng = np.random.default_rng([cfg.seed, 1])

        if history is None:
            history = self.world_cfg.history_slice()
        if policy is None:
            policy = OrchestrationPolicy(
                self.obs_dim, history=history, encoder=cfg.history_encoder,
                actor_hidden=cfg.actor_hidden, critic_hidden=cfg.critic_hidden,
                gru_hidden=cfg.gru_hidden,
            )  # fmt: skip
            set_think_prior(policy, cfg.think_prior)
        if policy.config.obs_dim != self.obs_dim:
            raise ValueError(f"policy expects obs_dim {policy.config.obs_dim}, world gives {self.obs_dim}")
        self.policy = policy
        self.optimizer = make_optimizer(policy, cfg)
        self.worlds = [_FleetWorld(self, i) for i in range(cfg.num_envs)]
        self.batch: FleetBatch | None = None
        self._init_loop()
        self.worlds_started = 0
        self.decisions = 0  # decisions answered so far (all worlds)
        self.forwards = 0  # policy forwards made for them
        self._buf: list[Transition] = []
        self._finals: list[Transition] = []
        self._finished: list[EpisodeStats] = []

    # -- decisions --------------------------------------------------------------------------

    def _answer(self, items: list[tuple[_FleetWorld, ExternalDecider, _Slot]]) -> None:
        """Sample, record and answer the given pending decisions: one forward for all of them
        (``batch_decisions``) or one each, in the same order (the same random draws)."""
        groups = [items] if self.batch_decisions else [[it] for it in items]
        for group in groups:
            obs = np.stack([s.obs for _, _, s in group])
            masks = np.stack([s.mask for _, _, s in group])
            action, logp, value = self._sampler.act(obs, masks)
            self.forwards += 1
            self.decisions += len(group)
            for (w, waiting, slot), a, lp, v in zip(group, action.tolist(), logp.tolist(),
                                                    value.tolist(), strict=True):
                t = Transition(slot.obs, slot.mask, w.offset + waiting.robot)
                t.action, t.logp, t.value = a, lp, v
                self._buf.append(t)
                slot.open = t
                slot.waiting = False
                w.driver.answer(waiting, a)

    # -- rollout ----------------------------------------------------------------------------

    def _final_values(self) -> None:
        if self._finals:
            obs = np.stack([t.final_obs for t in self._finals])
            for t, v in zip(self._finals, self._sampler.value(obs).tolist(), strict=True):
                t.final_value = v
            self._finals = []

    def collect_rollout(self) -> list[EpisodeStats]:
        """Collect ``n_steps`` completed transitions per world; return the finished episodes."""
        worlds = self.worlds
        self._finished = []
        # Open decisions carried from the previous rollout: re-evaluated by the current policy.
        carried = [s.open for w in worlds for s in w.slots if s.open is not None]
        self._buf = list(carried)
        self._sampler = RolloutSampler(self.policy, self.action_rng)  # this update's parameters
        with torch.inference_mode():
            if carried:
                obs = torch.from_numpy(np.stack([t.obs for t in carried]))
                masks = torch.from_numpy(np.stack([t.mask for t in carried]))
                acts = torch.as_tensor([t.action for t in carried], dtype=torch.int64)
                logp, _, val = self.policy.evaluate_actions(obs, masks, acts)
                for t, lp, v in zip(carried, logp.tolist(), val.tolist(), strict=True):
                    t.logp, t.value = lp, v
            if not self._started:
                for w in worlds:
                    w.reset()
                self._started = True
            for w in worlds:
                w.completions = 0
                w.cut = False
            for w in worlds:
                w.advance()
            self._final_values()
            active = [w for w in worlds if not w.cut]
            while active:  # a wave: every waiting robot of every active world
                self._answer([(w, waiting, s) for w in active for waiting, s in w.pending()])
                for w in active:
                    w.advance()
                self._final_values()
                active = [w for w in active if not w.cut]
            # Bootstrap: V(next observation) of every robot that is pending or in a step.
            last_values = np.zeros(sum(w.R for w in worlds), dtype=np.float32)
            nxt = [(w.offset + r, s.obs) for w in worlds for r, s in enumerate(w.slots)
                   if s.obs is not None and not s.finished]
            if nxt:
                vals = self._sampler.value(np.stack([o for _, o in nxt]))
                last_values[[g for g, _ in nxt]] = vals
        done = [t for t in self._buf if t.done]
        self._buf = []
        self.batch = FleetBatch.of(done, last_values, self.obs_dim)
        self.global_step += len(done)
        self.episodes += len(self._finished)
        return self._finished

    @property
    def rollout(self) -> FleetBatch:
        if self.batch is None:
            raise RuntimeError("no rollout yet: collect_rollout() first")
        return self.batch

    def close(self) -> None:
        for w in self.worlds:
            w.driver = None
