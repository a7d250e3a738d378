"""Training configuration and the ``paper`` / ``gpu`` / ``cpu`` / ``smoke`` presets (SPEC §3-§4)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from raytold_jax.env import EnvParams
from raytold_jax.planner.config import PlannerConfig, paper_config
from raytold_jax.told.config import MODEL_PRESETS, TOLDConfig
from raytold_jax.validation import (
    check_bool,
    check_choice,
    check_instance,
    check_int,
    check_number,
)

BEHAVIOURS = ("policy", "planner")
# Fields that only say how long to run and how often to report; a resumed run may change them.
SCHEDULE_FIELDS = ("total_steps", "log_every", "ckpt_every")


@dataclass(frozen=True)
class TrainConfig:
    """One training run. A *step* is one jitted train step: one env step in each of the
    ``n_envs`` envs, one buffer write and ``updates_per_step`` gradient updates (none during the
    first ``seed_steps`` steps, which act uniformly at random)."""

    told: TOLDConfig = field(default_factory=TOLDConfig)
    env: EnvParams = field(default_factory=EnvParams)
    n_envs: int = 256
    batch_size: int = 256
    buffer_capacity: int = 50_000  # transitions, all envs together
    total_steps: int = 20_000  # seed steps included
    seed_steps: int = 40
    updates_per_step: int = 1
    # Behaviour "policy": a sample of the policy prior plus Gaussian noise of this std
    # (normalised action units, i.e. a fraction of [3 m/s^2, pi/4 rad]), so exploration
    # survives a policy whose std has shrunk. "planner": the hybrid planner
    # (raytold_jax.planner with the model being trained) acts, with the settings ``planner``;
    # it costs K rollouts of H steps per env step. ``planner_envs`` (behaviour "planner" only)
    # lets the planner drive just the first that many envs and the noisy policy the rest, so
    # that the data also holds the policy's own actions, which the TD targets bootstrap from.
    behaviour: str = "policy"
    explore_std: float = 0.1
    planner: PlannerConfig | None = None
    planner_envs: int | None = None
    # Fraction of each batch whose first observation x_t is replaced by the view RAY-TOLD's
    # terminal value gets of it: the scan of x_{t-L}, L = ``planner_view_steps``, turned into
    # hypotheses and recast from the ego at t (``planner.hypotheses.predicted_observation``,
    # the very function that builds x_{k,H}). That view misses what the old scan did not see,
    # so Phi is otherwise computed on observations unlike any the encoder trained on. The
    # targets stay the real ones, so the model learns what such a view is worth. 0: real only.
    planner_view_fraction: float = 0.0
    planner_view_steps: int = 30  # L: the horizon H of the planner that will use the model
    # True: the windows stay real and each view is an extra input of the value loss alone (Q at
    # the view, fitted to its window's first TD target); False: the view replaces x_t for every
    # loss (consistency, reward, value and policy).
    planner_view_value_only: bool = False
    # Fresh episodes generated per step for the reset pool (``train.envs``): a reset costs ~80
    # env steps, so finished episodes draw from a pool refilled at this rate instead.
    resets_per_step: int = 16
    log_every: int = 50
    ckpt_every: int = 500
    seed: int = 0

    def __post_init__(self) -> None:
        owner = "TrainConfig"
        check_instance(owner, "told", self.told, (TOLDConfig,))
        check_instance(owner, "env", self.env, (EnvParams,))
        check_instance(owner, "planner", self.planner, (PlannerConfig, type(None)))
        ints = (
            "n_envs",
            "batch_size",
            "buffer_capacity",
            "total_steps",
            "seed_steps",
            "updates_per_step",
            "planner_view_steps",
            "resets_per_step",
            "log_every",
            "ckpt_every",
        )
        for name in ints:
            check_int(owner, name, getattr(self, name))
        check_int(owner, "seed", self.seed, minimum=None)
        check_choice(owner, "behaviour", self.behaviour, BEHAVIOURS)
        if self.resets_per_step > self.n_envs:
            raise ValueError(
                f"TrainConfig.resets_per_step ({self.resets_per_step}) must be <= n_envs "
                f"({self.n_envs}), the size of the reset pool"
            )
        if (self.behaviour == "planner") != (self.planner is not None):
            raise ValueError(
                "TrainConfig.planner must be given exactly when behaviour is 'planner'"
            )
        if self.planner_envs is not None:
            if self.behaviour != "planner":
                raise ValueError("TrainConfig.planner_envs needs behaviour 'planner'")
            check_int(owner, "planner_envs", self.planner_envs)
            if self.planner_envs > self.n_envs:
                raise ValueError(
                    f"TrainConfig.planner_envs must be <= n_envs ({self.n_envs}), "
                    f"got {self.planner_envs!r}"
                )
        check_number(owner, "explore_std", self.explore_std, finite=True, at_least=0)
        check_number(
            owner,
            "planner_view_fraction",
            self.planner_view_fraction,
            at_least=0,
            at_most=1,
            python_only=True,
        )
        check_bool(owner, "planner_view_value_only", self.planner_view_value_only)
        views_in_value_loss = self.planner_view_fraction > 0 and self.planner_view_value_only
        if not self.told.view_loss_trains_encoder and not views_in_value_loss:
            raise ValueError(
                "TrainConfig.told.view_loss_trains_encoder=False only acts on planner views in "
                "the value loss: set planner_view_fraction > 0 and planner_view_value_only=True"
            )
        rows_needed = max(self.told.horizon + self.lookback, self.seed_steps)
        if self.buffer_capacity // self.n_envs < rows_needed:
            raise ValueError(
                "TrainConfig.buffer_capacity must hold seed_steps and told.horizon (+ "
                f"planner_view_steps with planner views) rows of n_envs transitions: "
                f"{rows_needed} rows, got {self.buffer_capacity} for {self.n_envs} envs"
            )
        if self.seed_steps < self.told.horizon:
            raise ValueError(
                f"TrainConfig.seed_steps ({self.seed_steps}) must be >= told.horizon "
                f"({self.told.horizon}) so that the first update can sample a window"
            )
        if self.ckpt_every % self.log_every:
            raise ValueError(
                f"TrainConfig.ckpt_every ({self.ckpt_every}) must be a multiple of log_every "
                f"({self.log_every}): a checkpoint is written only after its losses were checked"
            )
        env, told = self.env, self.told
        pairs = {
            "n_beams": (told.n_beams, env.n_beams),
            "lidar_range": (told.lidar_range, env.lidar_range),
            "v_max": (told.v_max, env.v_max),
            "arena_x": (told.arena_x, (env.x_min, env.x_max)),
            "arena_y": (told.arena_y, (env.y_min, env.y_max)),
            "action_scale": (told.action_scale, (env.accel_max, env.steer_max)),
        }
        for name, (mine, theirs) in pairs.items():
            a, b = _flat(mine), _flat(theirs)
            same = len(a) == len(b) and all(
                math.isclose(x, y, rel_tol=1e-6) for x, y in zip(a, b, strict=True)
            )
            if not same:
                raise ValueError(
                    f"TrainConfig.told.{name} ({mine}) must match the env's ({theirs})"
                )

    @property
    def n_planner_envs(self) -> int:
        """How many envs (the first ones) the planner drives; the others act with the policy."""
        if self.behaviour != "planner":
            return 0
        return self.n_envs if self.planner_envs is None else self.planner_envs

    @property
    def lookback(self) -> int:
        """Steps before a sampled window the buffer must reach back (0 without planner views)."""
        return self.planner_view_steps if self.planner_view_fraction > 0 else 0

    @property
    def env_steps(self) -> int:
        """Environment transitions over the whole run."""
        return self.total_steps * self.n_envs

    def to_dict(self) -> dict:
        """JSON-ready nested dict."""
        data = dataclasses.asdict(self)
        data["env"] = self.env.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        data = dict(data)
        told = TOLDConfig.from_dict(data.pop("told"))
        env = EnvParams(**data.pop("env"))
        planner = data.pop("planner", None)  # absent from configs written before it existed
        if planner is not None:
            planner = PlannerConfig(
                **{k: tuple(v) if isinstance(v, list) else v for k, v in planner.items()}
            )
        return cls(told=told, env=env, planner=planner, **data)


def _flat(value: object) -> tuple[float, ...]:
    return tuple(float(x) for x in value) if isinstance(value, tuple) else (float(value),)


def _paper() -> TrainConfig:
    # Table I: 256 envs, batch 256, lr 1e-4, buffer 50 000, latent 128; TD-MPC2 5M-model sizes.
    return TrainConfig()


def _gpu() -> TrainConfig:
    # Table I's model, learning rate and update rule, sized for one large GPU (80-140 GB): 4x
    # the envs and the batch, the buffer grown with the envs (1 M transitions = 976 rows of 1024
    # envs, 1.5 GB of observations) and the resets with them. 500 000 steps = 500 000 updates,
    # the scale at which TD-MPC2 models converge. Divides over 1, 2, 4, 8 ... devices.
    return TrainConfig(
        n_envs=1024,
        batch_size=1024,
        buffer_capacity=1_000_000,
        total_steps=500_000,
        resets_per_step=64,
        log_every=500,
        ckpt_every=5_000,
    )


def _cpu() -> TrainConfig:
    # Sized for <= 60 min on a 2-core CPU (see BENCHMARKS.md): the cpu model preset (smaller
    # MLPs, SiLU, 2 Q heads), 16 envs, one update per step.
    return TrainConfig(
        told=MODEL_PRESETS["cpu"],
        n_envs=16,
        batch_size=128,
        buffer_capacity=50_000,
        # 15 000 steps (240 000 env steps): training success plateaus from ~100 000 env steps
        # on (docs/training.md); the shipped model is exactly this run, 19 min on 2 cores.
        total_steps=15_000,
        seed_steps=100,
        resets_per_step=1,
        log_every=100,
        ckpt_every=1_000,
    )


def _smoke() -> TrainConfig:
    # Under a minute end to end: tiny networks, a few envs, a few dozen steps.
    return TrainConfig(
        told=MODEL_PRESETS["smoke"],
        n_envs=4,
        batch_size=16,
        buffer_capacity=400,
        total_steps=60,
        seed_steps=10,
        resets_per_step=1,
        log_every=10,
        ckpt_every=20,
    )


PRESETS = {"paper": _paper, "gpu": _gpu, "cpu": _cpu, "smoke": _smoke}
# The planner that ``behaviour="planner"`` uses unless told otherwise: RAY-TOLD at the paper's
# best mixture ratio (Table II).
DEFAULT_PLANNER_ALPHA = 0.1


def preset(name: str, behaviour: str = "policy", **overrides: object) -> TrainConfig:
    """The named preset with top-level fields replaced by ``overrides``; ``behaviour="planner"``
    also sets ``planner`` to RAY-TOLD with alpha = 0.1 unless ``overrides`` gives one."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    if behaviour == "planner":
        overrides.setdefault("planner", paper_config(DEFAULT_PLANNER_ALPHA))
    return dataclasses.replace(PRESETS[name](), behaviour=behaviour, **overrides)
