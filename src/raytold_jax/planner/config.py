"""Planner configuration (SPEC §2, paper Table I)."""

from __future__ import annotations

import dataclasses
import math

from raytold_jax.validation import check_bool, check_choice, check_int, check_number, check_pair

METHODS = ("mppi", "raytold", "policy", "latent")
# Where the physics rollouts' obstacles come from (SPEC §2): the simulator's snapshot of the crowd
# (the paper's regime) or hypotheses from the LiDAR scan (the deployable one).
PERCEPTIONS = ("simulator", "lidar")
# (choose) Each regime's default PlannerConfig.inflation, calibrated on seeds >= 100 000
# (docs/calibration.md): beam hypotheses sit r behind the point each beam hit, so one obstacle's
# hypotheses span up to twice its width and shrunk discs (-0.2 m) reopen the gaps that exist;
# the simulator's centres are the true ones.
DEFAULT_INFLATION = {"lidar": -0.2, "simulator": 0.0}
NUM_ANCHORS = 7  # the mean, braking, keep-going, reverse, throttle, full-lock left and right
# Reductions of the Q heads ``told.q_value`` offers; named here so that importing the planner's
# config does not load the model package (a test keeps the two in step).
VALUE_HEADS = ("mean", "min")


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """MPPI / RAY-TOLD settings. Defaults are the paper's (Table I) plus the choices SPEC leaves
    open, each with its reason. The perception regime is the one exception: it defaults to
    "lidar", the regime that needs nothing but the observation; ``paper_config()`` gives the
    paper's "simulator" regime, as ``make eval`` does.

    Attributes:
      perception: where the physics rollouts' obstacles come from (SPEC §2): "simulator" (the
        paper's regime: the planner state carries the simulator's obstacle snapshot, centres,
        velocities and active mask, predicted at constant velocity) or "lidar" (the deployable
        regime: hypotheses from the scan alone). The model always reads the observation alone.
      method: "mppi" (physics rollouts only), "raytold" (policy mixture + learned terminal value),
        "policy" (the policy prior acting alone) or "latent" (TD-MPC2-style MPPI wholly in the
        learned latent space: d, R and C, no physics).
      num_samples: K, rollouts per iteration.
      horizon: H, steps of dt per rollout (30 = 3 s).
      iterations: M, MPPI refinements per call.
      temperature: lambda of the softmax weights exp(R / lambda).
      gamma: discount of the running reward and of the terminal value (gamma ** H).
      noise_std: (accel m/s^2, steer rad) standard deviation of the Gaussian perturbations.
      alpha: RAY-TOLD mixture ratio; the first floor(alpha * K) samples are drawn around u^pi.
      inflation: m added to the obstacle radius when rollouts measure clearance; None (the
        default) takes the regime's ``DEFAULT_INFLATION``. The terminal scan keeps the true
        radius.
      inflation_rate: m/s by which the inflation changes with prediction time; a negative rate
        trusts far constant-velocity predictions less (crowds turn), which keeps 3 s forecasts
        from closing every gap and freezing the ego.
      anchor_samples: replace the last NUM_ANCHORS samples by noise-free sequences: the current
        mean, braking to a stop, keep-going (zero acceleration, straight), full reverse, full
        throttle and full-lock arcs at constant speed, so that following the plan, stopping,
        backing away and the sharpest turns are always evaluated exactly (SPEC §6). Where the
        samples around the mean are too few, only the first ``num_anchor_samples`` of these are
        used, so that one noisy sample remains (none at alpha = 1).
      noise_correlation: beta of AR(1) noise over the horizon, eps_t = beta eps_{t-1} +
        sqrt(1 - beta^2) eta_t (same per-step variance); 0 is the paper's white noise. Correlated
        noise turns into whole arcs instead of a jitter that averages out over 3 s.
      policy_anchor: make the first of the floor(alpha K) policy samples u^pi itself, noise-free,
        so the policy's own plan is always scored exactly (the policy counterpart of the mean
        anchor). No effect when alpha K < 1.
      value_heads: how the terminal value Phi reduces the Q ensemble: "mean" of all heads
        (deterministic; TD-MPC2 plans with the mean of 2 random heads) or their "min"
        (pessimistic where the heads disagree, as on terminal views unlike any training scan).
      value_scale: factor on Phi in the rollout score, gamma^H * value_scale * Phi. 1 is SPEC §2.
        The learned value is compressed against the returns the planner collects
        (docs/raytold_attempts.md, "Is the value on the right scale?"); a factor fitted on
        calibration seeds restores the scale. RAY-TOLD only.
      use_terminal_value: add gamma^H Phi to live RAY-TOLD rollouts (SPEC §2). False is an ablation,
        not RAY-TOLD: the policy samples alone, scored by the physics part only.
    """

    method: str = "mppi"
    perception: str = "lidar"
    num_samples: int = 256
    horizon: int = 30
    iterations: int = 3
    temperature: float = 1.0
    gamma: float = 0.99
    # (choose) (1.5, 0.4): with AR(1) correlation it spans braking and full-lock arcs in one call;
    # calibrated on seeds >= 100 000 (docs/calibration.md).
    noise_std: tuple[float, float] = (1.5, 0.4)
    alpha: float = 0.0
    inflation: float | None = None
    inflation_rate: float = 0.0
    anchor_samples: bool = True
    noise_correlation: float = 0.8
    policy_anchor: bool = False
    value_heads: str = "mean"
    value_scale: float = 1.0
    use_terminal_value: bool = True

    def __post_init__(self) -> None:
        owner = "PlannerConfig"
        check_choice(owner, "method", self.method, METHODS)
        for name in ("num_samples", "horizon", "iterations"):
            check_int(owner, name, getattr(self, name))
        check_number(owner, "temperature", self.temperature, finite=True, above=0)
        check_number(owner, "gamma", self.gamma, above=0, below=1)
        check_pair(
            owner,
            "noise_std",
            self.noise_std,
            what="a pair (accel m/s^2, steer rad)",
            finite=True,
            at_least=0,
        )
        check_number(owner, "inflation_rate", self.inflation_rate, finite=True)
        check_number(owner, "alpha", self.alpha, at_least=0, at_most=1)
        if self.alpha > 0 and self.method not in ("raytold", "latent"):
            raise ValueError("PlannerConfig.alpha > 0 needs method='raytold' or 'latent'")
        check_number(owner, "noise_correlation", self.noise_correlation, at_least=0, below=1)
        for name in ("anchor_samples", "policy_anchor", "use_terminal_value"):
            check_bool(owner, name, getattr(self, name))
        check_choice(owner, "value_heads", self.value_heads, VALUE_HEADS)
        scale = check_number(owner, "value_scale", self.value_scale, finite=True, above=0)
        value_settings = [
            name
            for name, changed in (
                ("value_heads", self.value_heads != "mean"),
                ("value_scale", scale != 1.0),
                ("use_terminal_value", not self.use_terminal_value),
            )
            if changed
        ]
        if self.method != "raytold" and value_settings:
            raise ValueError(
                f"PlannerConfig.{', '.join(value_settings)}: RAY-TOLD's terminal value only; "
                f"leave at the default for method={self.method!r}"
            )
        dropped = [name for name in value_settings if name != "use_terminal_value"]
        if not self.use_terminal_value and dropped:
            raise ValueError(
                f"PlannerConfig.{', '.join(dropped)}: shapes the terminal value, "
                "which use_terminal_value=False drops; leave at the default"
            )
        check_choice(owner, "perception", self.perception, PERCEPTIONS)
        if self.inflation is None:
            object.__setattr__(self, "inflation", DEFAULT_INFLATION[self.perception])
        # m; -0.4 is minus the default obstacle radius, so an inflated disc keeps a size.
        check_number(owner, "inflation", self.inflation, finite=True, above=-0.4)

    @property
    def num_policy_samples(self) -> int:
        """floor(alpha * K): samples drawn around the policy's action sequence."""
        return int(math.floor(self.alpha * self.num_samples + 1e-9))

    @property
    def num_anchor_samples(self) -> int:
        """How many of the last samples are the noise-free anchors: NUM_ANCHORS, or as many of
        them (in the order listed under ``anchor_samples``) as leave one noisy sample around the
        mean; 0 without ``anchor_samples`` or when no sample is drawn around the mean."""
        if not self.anchor_samples:
            return 0
        return max(0, min(NUM_ANCHORS, self.num_samples - self.num_policy_samples - 1))

    def replace(self, **changes) -> PlannerConfig:
        """A copy with ``changes``; a new perception regime without an explicit inflation takes
        that regime's default."""
        if "perception" in changes and "inflation" not in changes:
            changes["inflation"] = None
        return dataclasses.replace(self, **changes)


def paper_config(alpha: float | None = None, perception: str = "simulator") -> PlannerConfig:
    """The paper's MPPI baseline (alpha None) or RAY-TOLD with the given alpha, in the paper's
    perception regime unless ``perception`` says otherwise."""
    if alpha is None:
        return PlannerConfig(perception=perception)
    return PlannerConfig(method="raytold", alpha=alpha, perception=perception)
