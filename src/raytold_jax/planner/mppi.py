"""MPPI and RAY-TOLD planning (SPEC §2, paper Algorithm 1) as one jittable ``plan`` function."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
from flax import struct

from raytold_jax.env.dynamics import action_bounds, bicycle_step, braking_accel, sanitize_action
from raytold_jax.env.environment import out_of_bounds
from raytold_jax.env.observation import EGO_SLICE, SPEED_INDEX, goal_from_observation
from raytold_jax.env.reward import reward_terms, total_reward
from raytold_jax.env.types import EnvParams, EnvState
from raytold_jax.planner.config import NUM_ANCHORS, PlannerConfig
from raytold_jax.planner.hypotheses import (
    Hypotheses,
    min_clearance,
    obstacle_snapshot,
    predicted_observation,
    regime_obstacles,
)

if TYPE_CHECKING:  # the model package is imported only by the planners that use it
    from raytold_jax.told import TOLDConfig


@struct.dataclass
class PlanState:
    """What ``plan`` carries between calls.

    obs (obs_size,): the latest observation (set it with ``observe`` before each call).
    mean (H, 2): the last optimised action sequence [accel, steer]; shifted by one step at the
    start of the next call (the warm start).
    obstacles: in the ``simulator`` perception regime, the simulator's obstacle snapshot taken
    with ``obs`` (``obstacle_snapshot``: centres (S, 2), velocities (S, 2), valid (S,), the
    active mask); None in the ``lidar`` regime, whose obstacles are inferred from ``obs``.
    """

    obs: jax.Array
    mean: jax.Array
    obstacles: Hypotheses | None = None


def _check_regime(cfg: PlannerConfig, env_state: EnvState | None, caller: str) -> None:
    if cfg.perception == "simulator" and env_state is None:
        raise ValueError(
            f"{caller}: perception='simulator' plans against the simulator's obstacles; pass the "
            "env state the observation was taken from"
        )
    if cfg.perception == "lidar" and env_state is not None:
        raise ValueError(
            f"{caller}: perception='lidar' plans from the observation alone; pass no env state "
            "(or use PlannerConfig(perception='simulator'))"
        )


def _init_call(cfg: PlannerConfig) -> str:
    """The ``init_plan_state`` call that builds a state for ``cfg``'s perception regime."""
    return f"init_plan_state(obs, cfg{', env_state' if cfg.perception == 'simulator' else ''})"


def _check_plan_state(state: PlanState, cfg: PlannerConfig, env_params: EnvParams) -> None:
    """Refuse, while ``plan`` traces, a state that is batched or built for other settings (the
    other perception regime, another observation size or horizon)."""
    if (state.obstacles is None) != (cfg.perception == "lidar"):
        held = "no obstacle snapshot" if state.obstacles is None else "an obstacle snapshot"
        raise ValueError(
            f"plan: PlannerConfig.perception={cfg.perception!r} but the planner state holds "
            f"{held}; build it with {_init_call(cfg)}"
        )
    obs_shape, mean_shape = tuple(jnp.shape(state.obs)), tuple(jnp.shape(state.mean))
    if len(obs_shape) != 1:
        raise ValueError(
            f"plan: one environment's state has obs of shape ({env_params.obs_size},), got "
            f"{obs_shape}; for a batch, vmap the planner: "
            "jax.vmap(plan, in_axes=(None, 0, 0))(params, states, keys)"
        )
    if obs_shape[0] != env_params.obs_size:
        raise ValueError(
            f"plan: the observation has {obs_shape[0]} floats, but EnvParams(n_beams="
            f"{env_params.n_beams}) observations have {env_params.obs_size} (6 ego and goal "
            "floats, then each beam's range and hit velocity)"
        )
    if mean_shape != (cfg.horizon, 2):
        raise ValueError(
            f"plan: the state's warm-start mean has shape {mean_shape}, but this planner's "
            f"horizon is {cfg.horizon}: build the state with {_init_call(cfg)} for the same "
            "PlannerConfig"
        )


def init_plan_state(
    obs: jax.Array, cfg: PlannerConfig | None = None, env_state: EnvState | None = None
) -> PlanState:
    """A fresh planner state for observation ``obs`` (..., obs_size), zero mean action sequence.

    In the ``simulator`` regime ``env_state`` (batched like ``obs``) is the state ``obs`` was
    observed from, and the state carries its ``obstacle_snapshot``; the ``lidar`` regime takes
    none. Either mismatch raises ``ValueError``.
    """
    cfg = cfg or PlannerConfig()
    _check_regime(cfg, env_state, "init_plan_state")
    obs = jnp.asarray(obs, jnp.float32)
    if obs.ndim == 0:
        raise ValueError("init_plan_state: obs must be an observation (obs_size,) or a batch")
    return PlanState(
        obs=obs,
        mean=jnp.zeros(obs.shape[:-1] + (cfg.horizon, 2), jnp.float32),
        obstacles=None if env_state is None else obstacle_snapshot(env_state),
    )


def observe(state: PlanState, obs: jax.Array, env_state: EnvState | None = None) -> PlanState:
    """The same planner state with a new observation ``obs`` (obs_size,), or (B, obs_size) for a
    batched state (the warm-start mean is kept) and, for a
    ``simulator``-regime state, the obstacle snapshot of ``env_state`` (required there; ignored
    by a ``lidar``-regime state, so one loop serves both)."""
    state = state.replace(obs=jnp.asarray(obs, jnp.float32))
    if state.obstacles is None:
        return state
    if env_state is None:
        raise ValueError(
            "observe: this planner state is in the 'simulator' perception regime; pass the env "
            "state the observation was taken from, so its obstacle snapshot is not stale"
        )
    return state.replace(obstacles=obstacle_snapshot(env_state))


def braking_sequence(speed: jax.Array, horizon: int, env_params: EnvParams) -> jax.Array:
    """(H, 2) open-loop actions that stop the ego as fast as allowed and then hold it, no steer."""

    def brake(v, _):
        accel = braking_accel(v, env_params)
        return v + accel * env_params.dt, accel

    _, accel = jax.lax.scan(brake, speed, None, length=horizon)
    return jnp.stack([accel, jnp.zeros_like(accel)], axis=-1)


def correlated_noise(key: jax.Array, num: int, horizon: int, beta: float) -> jax.Array:
    """(num, horizon, 2) unit-variance AR(1) noise along the horizon (white for beta = 0)."""
    white = jax.random.normal(key, (horizon, num, 2))
    if beta == 0.0:
        return jnp.swapaxes(white, 0, 1)
    scale = (1.0 - beta**2) ** 0.5

    def ar(prev, eta):
        nxt = beta * prev + scale * eta
        return nxt, nxt

    _, noise = jax.lax.scan(ar, white[0], white[1:])
    return jnp.swapaxes(jnp.concatenate([white[:1], noise]), 0, 1)


def anchor_sequences(speed: jax.Array, horizon: int, env_params: EnvParams) -> jax.Array:
    """(NUM_ANCHORS - 1, H, 2) fixed manoeuvres scored in every iteration besides the mean:
    brake to a stop, keep going, full reverse, full throttle, and full-lock arcs both ways."""
    zeros = jnp.zeros((horizon, 2))
    accel = jnp.stack([env_params.accel_max, 0.0])
    steer = jnp.stack([0.0, env_params.steer_max])
    return jnp.stack(
        [
            braking_sequence(speed, horizon, env_params),
            zeros,
            zeros - accel,
            zeros + accel,
            zeros + steer,
            zeros - steer,
        ]
    )


def rollout(
    ego: jax.Array,
    goal: jax.Array,
    hypotheses: Hypotheses,
    actions: jax.Array,
    cfg: PlannerConfig,
    env_params: EnvParams,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Score K action sequences with the bicycle model against the predicted hypotheses.

    ego (4,); goal (2,); actions (K, H, 2), already clipped. The running reward is the env's
    ``reward_terms`` on each predicted state, with d_obs the clearance to the hypotheses
    (inflated by ``cfg.inflation``) predicted to that step; leaving the arena scores as a
    collision (d_obs = 0). Failures are absorbing: from the first failing step the ego stays where
    it is and every later step scores as that step, which is scored at zero speed and without
    the goal bonus. Unlike the env's d_obs (a LiDAR range, >= 0), this one is negative inside a
    disc, which deepens a crash step's side penalty (docs/known_limits.md).

    Returns (discounted return over H (K,), final ego (K, 4), failed (K,), failing step's
    reward (K,)).
    """
    num_samples = actions.shape[0]

    def one_step(carry, inputs):
        state, failed, failure_reward, ret = carry
        action, tau = inputs
        proposed = bicycle_step(state, action, env_params)
        t_ahead = (tau + 1) * env_params.dt
        radius = env_params.obstacle_radius + cfg.inflation + cfg.inflation_rate * t_ahead
        d_obs = min_clearance(proposed[:, :2], hypotheses.at(t_ahead), hypotheses.valid, radius)
        d_obs = jnp.minimum(d_obs, env_params.lidar_range)
        d_obs = jnp.where(out_of_bounds(proposed[:, :2], env_params), 0.0, d_obs)
        fails_now = ~failed & (d_obs < env_params.collision_distance)
        # A crash stops the car: the failing state is scored at zero speed and without the goal
        # bonus, so that no speed, progress or goal term makes running into an obstacle (inside
        # the goal region too) look better than braking before it; later steps repeat it.
        proposed = proposed.at[:, 3].set(jnp.where(fails_now, 0.0, proposed[:, 3]))
        terms = reward_terms(
            proposed, goal, d_obs, env_params.collision_distance, env_params.goal_radius
        )
        terms["goal"] = jnp.where(fails_now, 0.0, terms["goal"])
        reward = jnp.where(failed, failure_reward, total_reward(terms))
        state = jnp.where(failed[:, None], state, proposed)
        failure_reward = jnp.where(failed, failure_reward, reward)
        failed = failed | fails_now
        ret = ret + cfg.gamma**tau * reward
        return (state, failed, failure_reward, ret), None

    init = (
        jnp.broadcast_to(ego, (num_samples, 4)),
        jnp.zeros(num_samples, bool),
        jnp.zeros(num_samples),
        jnp.zeros(num_samples),
    )
    xs = (jnp.swapaxes(actions, 0, 1), jnp.arange(cfg.horizon, dtype=jnp.float32))
    (final, failed, failure_reward, ret), _ = jax.lax.scan(one_step, init, xs)
    return ret, final, failed, failure_reward


def terminal_observations(
    final_ego: jax.Array,
    goal: jax.Array,
    hypotheses: Hypotheses,
    cfg: PlannerConfig,
    env_params: EnvParams,
) -> jax.Array:
    """x_{k,H} (K, obs_size): each rollout's end state (K, 4) with a scan cast there against the
    hypotheses predicted to t + H (``predicted_observation``)."""
    t_ahead = cfg.horizon * env_params.dt
    return jax.vmap(lambda ego: predicted_observation(ego, goal, hypotheses, t_ahead, env_params))(
        final_ego
    )


def mppi_weights(returns: jax.Array, temperature: float) -> jax.Array:
    """MPPI's weights (K,) of the returns (K,): softmax(R / lambda) with the max subtracted,
    finite for returns of any finite size."""
    return jax.nn.softmax(returns / temperature)


ScoreFn = Callable[[jax.Array], jax.Array]


def shift_mean(mean: jax.Array) -> jax.Array:
    """The warm start (H, 2): last call's mean advanced one step, its last action repeated."""
    return jnp.concatenate([mean[1:], mean[-1:]], axis=0)


def sample_actions(
    mean: jax.Array,
    u_pi: jax.Array,
    anchors: jax.Array,
    key: jax.Array,
    cfg: PlannerConfig,
    bounds: jax.Array,
) -> jax.Array:
    """One MPPI iteration's K action sequences (K, H, 2), clipped to ``bounds``: the first
    floor(alpha K) around ``u_pi`` (H, 2), the rest around ``mean`` (H, 2), with AR(1) noise;
    with ``cfg.anchor_samples`` the last ``cfg.num_anchor_samples`` are the mean itself and
    ``anchors`` (NUM_ANCHORS in all, fewer when K - floor(alpha K) is small)."""
    noise_std = jnp.asarray(cfg.noise_std, jnp.float32)
    around_policy = (jnp.arange(cfg.num_samples) < cfg.num_policy_samples)[:, None, None]
    noise = noise_std * correlated_noise(key, cfg.num_samples, cfg.horizon, cfg.noise_correlation)
    if cfg.policy_anchor and cfg.num_policy_samples > 0:
        noise = noise.at[0].set(0.0)
    actions = jnp.clip(jnp.where(around_policy, u_pi, mean) + noise, -bounds, bounds)
    num_fixed = cfg.num_anchor_samples
    if num_fixed:
        fixed = jnp.concatenate([jnp.clip(mean, -bounds, bounds)[None], anchors])
        if num_fixed < NUM_ANCHORS:
            fixed = fixed[:num_fixed]
        actions = actions.at[-num_fixed:].set(fixed)
    return actions


def optimise(
    mean: jax.Array,
    u_pi: jax.Array,
    anchors: jax.Array,
    score: ScoreFn,
    key: jax.Array,
    cfg: PlannerConfig,
    bounds: jax.Array,
) -> jax.Array:
    """M MPPI iterations (a ``lax.scan``) of Algorithm 1 around ``mean`` (H, 2): each draws its
    samples with ``sample_actions`` (around ``u_pi`` (H, 2) and the current mean, ``anchors``
    (NUM_ANCHORS - 1, H, 2)), and ``score`` maps actions (K, H, 2) to returns (K,).
    """

    def iteration(mean, iter_key):
        actions = sample_actions(mean, u_pi, anchors, iter_key, cfg, bounds)
        weights = mppi_weights(score(actions), cfg.temperature)
        return jnp.einsum("k,khd->hd", weights, actions), None

    mean, _ = jax.lax.scan(iteration, mean, jax.random.split(key, cfg.iterations))
    return mean


# A proposer maps (model params, clean observation, the simulator's obstacle snapshot or None,
# shifted mean, key) to the new mean (H, 2).
Proposer = Callable[[Any, jax.Array, Hypotheses | None, jax.Array, jax.Array], jax.Array]


def proposal_setup(
    params: Any,
    obs: jax.Array,
    snapshot: Hypotheses | None,
    cfg: PlannerConfig,
    env_params: EnvParams,
    model_cfg: TOLDConfig | None,
) -> tuple[jax.Array, jax.Array, Hypotheses, jax.Array, jax.Array]:
    """What a physics plan call fixes before sampling, from the clean observation (obs_size,):
    ego (4,), goal (2,), the obstacles of the perception regime (the simulator's ``snapshot``,
    or the scan's hypotheses when it is None), u^pi (H, 2; zeros unless RAY-TOLD) and the
    anchors (NUM_ANCHORS - 1, H, 2)."""
    ego = obs[EGO_SLICE]
    goal = goal_from_observation(obs)
    hypotheses = regime_obstacles(obs, env_params, snapshot)
    if cfg.method == "raytold":
        from raytold_jax.planner.latent import policy_sequence

        u_pi = policy_sequence(params, obs, cfg.horizon, model_cfg)
    else:
        u_pi = jnp.zeros((cfg.horizon, 2), jnp.float32)
    anchors = anchor_sequences(ego[SPEED_INDEX], cfg.horizon, env_params)
    return ego, goal, hypotheses, u_pi, anchors


def physics_scores(
    params: Any,
    ego: jax.Array,
    goal: jax.Array,
    hypotheses: Hypotheses,
    actions: jax.Array,
    cfg: PlannerConfig,
    env_params: EnvParams,
    model_cfg: TOLDConfig | None,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The scores (K,) MPPI and RAY-TOLD rank actions (K, H, 2) by, and their parts: ``final``
    ego (K, 4), ``failed`` (K,) and, for RAY-TOLD with its value, ``terminal_obs`` x_{k,H}
    (K, obs_size) and ``value`` Phi (K,) before ``cfg.value_scale``."""
    returns, final, failed, failure_reward = rollout(
        ego, goal, hypotheses, actions, cfg, env_params
    )
    parts = {"final": final, "failed": failed}
    # Beyond the horizon a failed rollout keeps scoring as its failing step forever, so a
    # collision is worth less than avoiding it while the learned value stays above the crash
    # step's reward / (1 - gamma), -13 000 or below (Phi stays within a few hundred in practice;
    # the crash step has no goal, speed or progress bonus, see ``rollout``). A live rollout gets
    # the learned value C(h(x_H), pi(h(x_H))) (zero for the baseline and the
    # ``use_terminal_value=False`` ablation).
    if cfg.method == "raytold" and cfg.use_terminal_value:
        from raytold_jax.planner.latent import terminal_value

        parts["terminal_obs"] = terminal_observations(final, goal, hypotheses, cfg, env_params)
        parts["value"] = terminal_value(params, parts["terminal_obs"], model_cfg, cfg.value_heads)
        live_value = parts["value"]
        if cfg.value_scale != 1.0:  # keeps SPEC's program unchanged at the default
            live_value = cfg.value_scale * live_value
    else:
        live_value = jnp.zeros_like(returns)
    tail = jnp.where(failed, failure_reward / (1.0 - cfg.gamma), live_value)
    return returns + cfg.gamma**cfg.horizon * tail, parts


def physics_proposer(
    cfg: PlannerConfig, env_params: EnvParams, model_cfg: TOLDConfig | None
) -> Proposer:
    """MPPI (``mppi``) and RAY-TOLD (``raytold``): physics rollouts against the hypotheses, plus
    for RAY-TOLD the policy mixture and the learned terminal value."""
    bounds = action_bounds(env_params)

    def propose(
        params: Any, obs: jax.Array, snapshot: Hypotheses | None, mean: jax.Array, key: jax.Array
    ) -> jax.Array:
        ego, goal, hypotheses, u_pi, anchors = proposal_setup(
            params, obs, snapshot, cfg, env_params, model_cfg
        )

        def score(actions: jax.Array) -> jax.Array:
            scores, _ = physics_scores(
                params, ego, goal, hypotheses, actions, cfg, env_params, model_cfg
            )
            return scores

        return optimise(mean, u_pi, anchors, score, key, cfg, bounds)

    return propose


def policy_proposer(
    cfg: PlannerConfig, env_params: EnvParams, model_cfg: TOLDConfig | None
) -> Proposer:
    """The policy prior acting alone: its latent unroll u^pi is the plan (no obstacles used)."""
    from raytold_jax.planner.latent import policy_sequence

    def propose(
        params: Any, obs: jax.Array, snapshot: Hypotheses | None, mean: jax.Array, key: jax.Array
    ) -> jax.Array:
        return policy_sequence(params, obs, cfg.horizon, model_cfg)

    return propose


def latent_proposer(
    cfg: PlannerConfig, env_params: EnvParams, model_cfg: TOLDConfig | None
) -> Proposer:
    """TD-MPC2-style planning wholly in latent space: MPPI over d, R and C (no physics, no
    hypotheses, no snapshot), with the same policy mixture and anchors as RAY-TOLD."""
    from raytold_jax.planner.latent import latent_returns, policy_sequence

    bounds = action_bounds(env_params)

    def propose(
        params: Any, obs: jax.Array, snapshot: Hypotheses | None, mean: jax.Array, key: jax.Array
    ) -> jax.Array:
        u_pi = policy_sequence(params, obs, cfg.horizon, model_cfg)

        def score(actions: jax.Array) -> jax.Array:
            return latent_returns(params, obs, actions, cfg.gamma, model_cfg)

        anchors = anchor_sequences(obs[SPEED_INDEX], cfg.horizon, env_params)
        return optimise(mean, u_pi, anchors, score, key, cfg, bounds)

    return propose


PROPOSERS = {
    "mppi": physics_proposer,
    "raytold": physics_proposer,
    "policy": policy_proposer,
    "latent": latent_proposer,
}


def make_plan(
    cfg: PlannerConfig | None = None,
    env_params: EnvParams | None = None,
    model_cfg: TOLDConfig | None = None,
) -> Callable[[Any, PlanState, jax.Array], tuple[jax.Array, PlanState]]:
    """Build ``plan(params, state, key) -> (action (2,), state)``.

    ``params`` is the TOLD model's parameter pytree (ignored, may be None, for ``method="mppi"``);
    ``model_cfg`` is its ``TOLDConfig``. Left out, it is the model preset (paper, cpu, smoke:
    ``told.MODEL_PRESETS``) whose shapes the parameters have, found when ``plan`` is traced, so
    ``make_plan(cfg)`` serves the shipped model (cpu preset) and any preset's ``make train`` run;
    a model of another config needs its config, as ``told.load_params`` returns it. Parameters
    whose structure or shapes do not fit ``model_cfg`` are refused with a ``ValueError`` when
    ``plan`` is first traced (settings that leave the shapes alone, such as the activation,
    cannot be checked from the parameters). ``plan`` is pure, jittable and
    vmappable over (state, key): one call is one XLA program, the iterations and the horizon are
    ``lax.scan``s. A non-finite observation (or obstacle snapshot) gives a braking, zero-steer
    action and leaves the warm-start mean unchanged.

    ``cfg.perception`` picks where the physics rollouts' obstacles come from; a ``PlanState``
    from ``init_plan_state`` in the other regime is refused with a ``ValueError`` at trace time.
    """
    cfg = cfg or PlannerConfig()
    env_params = env_params or EnvParams()
    if not isinstance(cfg, PlannerConfig):
        raise TypeError(f"make_plan: cfg must be a PlannerConfig, got {type(cfg).__name__}")
    if not isinstance(env_params, EnvParams):
        raise TypeError(
            f"make_plan: env_params must be an EnvParams, got {type(env_params).__name__} "
            "(the arguments are make_plan(cfg, env_params, model_cfg))"
        )
    learned = cfg.method != "mppi"
    if learned:
        from raytold_jax.told import TOLDConfig, check_params, model_config_of

        if model_cfg is not None and not isinstance(model_cfg, TOLDConfig):
            raise TypeError(
                f"make_plan: model_cfg must be a TOLDConfig, got {type(model_cfg).__name__}"
            )

    def plan(params: Any, state: PlanState, key: jax.Array) -> tuple[jax.Array, PlanState]:
        _check_plan_state(state, cfg, env_params)  # Python-level, while tracing: shapes are static
        model = model_cfg
        if learned:
            if params is None:
                raise ValueError(
                    f"plan: method {cfg.method!r} needs the TOLD model's parameters, got None; "
                    "load them with `params, model_cfg = raytold_jax.told.load_params(path)`"
                )
            model = model_config_of(params) if model_cfg is None else model_cfg
            check_params(params, model)
        propose = PROPOSERS[cfg.method](cfg, env_params, model)
        obs_ok = jnp.all(jnp.isfinite(state.obs))
        if state.obstacles is not None:
            seen = (state.obstacles.centres, state.obstacles.velocities)
            obs_ok = obs_ok & jnp.all(jnp.isfinite(jnp.stack(seen)))
        obs = jnp.where(obs_ok, state.obs, 0.0)
        snapshot = jax.tree.map(lambda x: jnp.where(obs_ok, x, jnp.zeros_like(x)), state.obstacles)
        # A non-finite warm start (a caller's) restarts from zeros rather than braking forever.
        warm = jnp.where(jnp.isfinite(state.mean), state.mean, 0.0)
        mean = propose(params, obs, snapshot, shift_mean(warm), key)
        # sanitize_action turns the NaN of a bad observation into braking on the best speed known.
        safe_ego = jnp.nan_to_num(state.obs[EGO_SLICE], nan=0.0, posinf=0.0, neginf=0.0)
        action, _ = sanitize_action(jnp.where(obs_ok, mean[0], jnp.nan), safe_ego, env_params)
        mean = jnp.where(obs_ok, mean, state.mean)
        return action, state.replace(mean=mean)

    return plan
