"""The roofline benchmark's matmul accounting (benchmarks/bench_roofline.py): which dots a
program runs, how often, and which compiled kernels hold them."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_roofline  # noqa: E402


def test_dot_uses_counts_scans_conds_and_batches() -> None:
    w = jnp.ones((8, 4))
    heads = jnp.ones((3, 8, 5))

    def program(x: jax.Array, flag: jax.Array) -> jax.Array:
        def body(carry, _):  # a (2, 8) @ (8, 4) seven times
            return carry, carry @ w

        _, ys = jax.lax.scan(body, x, None, length=7)
        # the costlier branch counts: one (2, 8) @ (8, 4) against two
        z = jax.lax.cond(flag, lambda v: v @ w, lambda v: (v @ w) + (v @ w), x)
        batched = jax.vmap(lambda h: x @ h)(heads)  # heads stacked on a batch axis
        return ys.sum() + z.sum() + batched.sum()

    jaxpr = jax.make_jaxpr(program)(jnp.ones((2, 8)), True).jaxpr
    uses = bench_roofline.dot_uses(jaxpr)
    plain = bench_roofline.DotShape((2, 8), (8, 4), (((1,), (0,)), ((), ())))
    assert uses[plain] == 7 + 2
    assert plain.flops == 2 * 2 * 4 * 8
    (stacked,) = [s for s in uses if s != plain]
    assert uses[stacked] == 1
    assert stacked.flops == 2 * (3 * 2 * 5) * 8  # x is shared: one dot with a 3 x 5 output
    assert bench_roofline.dot_flops(jaxpr) == 9 * plain.flops + stacked.flops
    assert plain.label() == "(2 x [8]) @ ([8] x 4)"
    assert stacked.label() == "(2 x [8]) @ (3 x [8] x 5)"


def test_bound_at_shapes_adds_the_dots_one_at_a_time_and_the_rest_at_the_ceilings() -> None:
    br = bench_roofline
    shape = br.DotShape((4, 8), (8, 2), (((1,), (0,)), ((), ())))
    piece = {"flops": 3 * shape.flops + 1e3, "dot_flops": 3 * shape.flops, "transcendentals": 50}
    alone = {shape: {br.SIDE_BY_SIDE: 1e-6, br.ONE_AT_A_TIME: 2e-6}}
    dots_s, bound = br.bound_at_shapes({shape: 3}, alone, piece, mm_peak=1e9, tr_peak=1e8)
    assert dots_s == pytest.approx(6e-6)
    assert bound == pytest.approx(6e-6 + 1e3 / 1e9 + 50 / 1e8)


def test_the_bound_takes_each_shape_at_its_fastest_dot_library() -> None:
    br = bench_roofline
    wide = br.DotShape((4, 8), (8, 2), (((1,), (0,)), ((), ())))
    tall = br.DotShape((8, 4), (4, 2), (((1,), (0,)), ((), ())))
    by_library = {  # YNNPACK's faster on the first shape, XLA's own on the second
        wide: {"ynn": {br.ONE_AT_A_TIME: 1e-6}, "own": {br.ONE_AT_A_TIME: 3e-6}},
        tall: {"ynn": {br.ONE_AT_A_TIME: 5e-6}, "own": {br.ONE_AT_A_TIME: 2e-6}},
    }
    fastest = br.fastest_dots(by_library)
    assert fastest == {wide: by_library[wide]["ynn"], tall: by_library[tall]["own"]}
    piece = {"flops": 2 * wide.flops + tall.flops, "dot_flops": 0.0, "transcendentals": 0}
    piece["dot_flops"] = piece["flops"]
    dots_s, _ = br.bound_at_shapes({wide: 2, tall: 1}, fastest, piece, mm_peak=1e9, tr_peak=1e8)
    assert dots_s == pytest.approx(2 * 1e-6 + 2e-6)
    # a chain of them timed faster than their sum one at a time caps the dots' time
    dots_s, bound = br.bound_at_shapes(
        {wide: 2, tall: 1}, fastest, piece, mm_peak=1e9, tr_peak=1e8, chained_s=3e-6
    )
    assert dots_s == bound == pytest.approx(3e-6)
    slower_chain = dict(mm_peak=1e9, tr_peak=1e8, chained_s=9e-6)  # the sum stands
    assert br.bound_at_shapes({wide: 2, tall: 1}, fastest, piece, **slower_chain)[0] == (
        pytest.approx(4e-6)
    )


def test_the_chained_dots_take_the_fastest_repeat_under_any_library() -> None:
    from common import Timing

    br = bench_roofline
    reduce_only, no_ynn = br.OTHER_LIBRARIES
    profiles = {
        "ablations": {br.ABLATION_DOTS_ALONE: Timing([5e-3, 4e-3, 6e-3], [0.0] * 3)},
        "libraries": {
            "timed": {
                (reduce_only, br.ABLATION_DOTS_ALONE): Timing([3.5e-3, 3.2e-3], [0.0] * 2),
                (no_ynn, br.ABLATION_DOTS_ALONE): Timing([3.4e-3, 3.3e-3], [0.0] * 2),
                (reduce_only, br.PASS_AS_SHIPPED): Timing([1e-3], [0.0]),  # not a chain of dots
            }
        },
    }
    assert br.chained_dots_seconds(profiles) == 3.2e-3  # a fastest repeat, not a median


def test_dot_seconds_subtracts_the_call_overhead_and_falls_back_only_below_zero() -> None:
    from common import Timing

    br = bench_roofline

    def timed(side: float, one: float, overhead: float) -> dict:
        return {
            br.SIDE_BY_SIDE: Timing([side * br.DOTS_PER_CALL, 1.0], [0.1, 0.1]),
            br.ONE_AT_A_TIME: Timing([one, 1.0], [1.5 * one, 1.5]),
            br.CALL_OVERHEAD: Timing([overhead, 1.0], [0.1, 0.1]),
        }

    assert br.dot_seconds(timed(1e-4, 3e-4, 2e-5)) == pytest.approx(
        {br.SIDE_BY_SIDE: 1e-4, br.ONE_AT_A_TIME: 2.8e-4, br.CORES_BUSY: 1.5}
    )
    # faster than side by side: kept as measured
    assert br.dot_seconds(timed(1e-4, 9e-5, 2e-5))[br.ONE_AT_A_TIME] == pytest.approx(7e-5)
    # the overhead's noise above the dot's own time: side by side instead
    assert br.dot_seconds(timed(1e-4, 1e-5, 2e-5))[br.ONE_AT_A_TIME] == pytest.approx(1e-4)


def test_shape_timers_time_the_shape_and_an_overhead_call_of_its_output_size() -> None:
    br = bench_roofline
    shape = br.DotShape((3, 16, 8), (3, 8, 4), (((2,), (1,)), ((0,), (0,))))
    timers = br.shape_timers(shape)
    assert set(timers) == set(br.SHAPE_FORMS)
    side, one, overhead = (timers[form]() for form in br.SHAPE_FORMS)
    assert len(side) == br.DOTS_PER_CALL and side[0].shape == (3, 16, 4)
    assert one.shape == overhead.shape == (3, 16, 4)
    # the same shape with XLA's own dot kernels: still one kernel per dot, the same product
    own = br.shape_timers(shape, br.DOT_LIBRARIES["XLA's own"])
    assert set(own) == set(br.SHAPE_FORMS)
    assert jnp.allclose(own[br.ONE_AT_A_TIME](), one, rtol=1e-5, atol=1e-5)
    assert len(own[br.SIDE_BY_SIDE]()) == br.DOTS_PER_CALL


def test_matmul_kernels_finds_the_fusion_around_a_dot() -> None:
    def program(x: jax.Array, w: jax.Array) -> tuple[jax.Array, jax.Array]:
        return jnp.tanh(x @ w), jnp.exp(x).sum(axis=1)

    args = (jnp.ones((64, 32)), jnp.ones((32, 16)))
    text = jax.jit(program).lower(*args).compile().as_text()
    found = bench_roofline.matmul_kernels(text)
    assert found, "no kernel holds the dot"
    entry = text[text.index("\nENTRY") :].split("\n}", 1)[0].splitlines()[1:]
    kernels = {
        line.split("=")[0].strip().removeprefix("ROOT ").removeprefix("%"): line
        for line in entry
        if "=" in line
    }
    for name, line in kernels.items():
        if name in found:
            assert "f32[64,16]" in line  # the dot's result (or the fusion producing it)
        elif "f32[64]" in line.split("=", 1)[1].split("(")[0]:
            assert name not in found  # the exp and row sum: no matmul
    assert any("f32[64]" in line.split("=", 1)[1].split("(")[0] for line in kernels.values())


def test_split_batch_args_shards_what_has_the_batch_axis_and_replicates_keys() -> None:
    from common import same_results, split_batch_args
    from jax.sharding import PartitionSpec

    from raytold_jax.distributed import DATA_AXIS, data_mesh

    key = jax.random.PRNGKey(0)
    batch = {"pos": jnp.zeros((4, 60, 2)), "active": jnp.ones((4, 60), bool)}
    obs = jnp.zeros((4, 186))
    split_key, split_batch, split_obs = split_batch_args((key, batch, obs), data_mesh())
    assert split_key.sharding.spec == PartitionSpec()
    assert split_batch["pos"].sharding.spec == PartitionSpec(DATA_AXIS)
    assert split_batch["active"].sharding.spec == PartitionSpec(DATA_AXIS)
    assert split_obs.sharding.spec == PartitionSpec(DATA_AXIS)
    assert same_results((key, batch, obs), (split_key, split_batch, split_obs))
    assert not same_results(obs, obs + 1.0)
    assert not same_results((obs,), (obs, obs))


def test_host_cores_as_devices_asks_before_jax_starts_and_leaves_a_started_process_alone(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import os
    import subprocess

    from common import HOST_DEVICES_FLAG, host_cores_as_devices

    jnp.zeros(1).block_until_ready()  # this process's backend has started
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert host_cores_as_devices() == jax.local_device_count()
    assert "XLA_FLAGS" not in os.environ
    # In a fresh process it asks for one device per core, and keeps a count already given.
    script = (
        "import sys; sys.path.insert(0, 'benchmarks'); from common import host_cores_as_devices;"
        " n = host_cores_as_devices(); import jax; print(n, jax.device_count())"
    )
    root = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    cores = len(os.sched_getaffinity(0))
    fresh = subprocess.run(
        [sys.executable, "-c", script], cwd=root, env=env, capture_output=True, text=True
    )
    assert fresh.stdout.split() == [str(cores), str(cores)], fresh.stderr
    env["XLA_FLAGS"] = f"{HOST_DEVICES_FLAG}=3"
    given = subprocess.run(
        [sys.executable, "-c", script], cwd=root, env=env, capture_output=True, text=True
    )
    assert given.stdout.split() == ["3", "3"], given.stderr


def _smoke_model() -> tuple[dict, object, jax.Array]:
    from raytold_jax.told import MODEL_PRESETS, init_params

    cfg = MODEL_PRESETS["smoke"]
    obs = jax.random.uniform(jax.random.PRNGKey(1), (6, 186), minval=-1.0, maxval=1.0)
    return init_params(jax.random.PRNGKey(0), cfg), cfg, obs


def test_networks_without_norms_leave_out_the_layernorms_and_activations_and_restore_them() -> None:
    from raytold_jax.told import encode, networks
    from raytold_jax.told.math import simnorm
    from raytold_jax.told.normalize import normalize_observation

    params, cfg, obs = _smoke_model()
    shipped_mlp = networks.MLP
    with bench_roofline.networks_without_norms():
        bare = encode(params, obs, cfg)
    assert networks.MLP is shipped_mlp
    features = normalize_observation(obs, cfg)
    by_hand = simnorm(bench_roofline.dense_chain(params["encoder"], features), cfg.simnorm_dim)
    assert jnp.allclose(bare, by_hand, atol=1e-6)
    assert not jnp.allclose(encode(params, obs, cfg), bare, atol=1e-3)  # the shipped one is back
    with pytest.raises(RuntimeError), bench_roofline.networks_without_norms():
        raise RuntimeError("a failing trace")
    assert networks.MLP is shipped_mlp


def test_value_dots_alone_run_exactly_the_fused_value_pass_dots() -> None:
    from raytold_jax.planner.latent import terminal_value
    from raytold_jax.told.normalize import normalize_observation

    params, cfg, obs = _smoke_model()
    ablations = bench_roofline.value_ablations(
        (lambda m, o: terminal_value(m, o, cfg), (params, obs)), cfg
    )

    def dots(fn, *args) -> object:
        return bench_roofline.dot_uses(jax.make_jaxpr(fn)(*args).jaxpr)

    shipped = dots(lambda m, o: terminal_value(m, o, cfg), params, obs)
    alone_fn, alone_args = ablations[bench_roofline.ABLATION_DOTS_ALONE]
    assert jnp.allclose(alone_args[1], normalize_observation(obs, cfg), atol=1e-6)
    assert dots(alone_fn, *alone_args) == shipped
    without_fn, without_args = ablations[bench_roofline.ABLATION_WITHOUT_NORMS]
    assert dots(without_fn, *without_args) == shipped
    assert without_fn(*without_args).shape == (obs.shape[0],)
    # the patch took: the shipped pass's LayerNorms' rsqrt is gone
    shipped_text = str(jax.make_jaxpr(lambda m, o: terminal_value(m, o, cfg))(params, obs))
    assert "rsqrt" in shipped_text
    assert "rsqrt" not in str(jax.make_jaxpr(without_fn)(*without_args))


def test_ablation_verdict_says_what_the_goal_leaves_for_the_work_between_the_dots() -> None:
    def verdict(shipped: float, without: float, alone: float, goal: float) -> str:
        return bench_roofline.ablation_verdict(
            shipped_s=shipped,
            without_s=without,
            alone_s=alone,
            alone_best_s=alone - 0.5e-3,
            transcendentals_s=0.5e-3,
            between_s=2e-3,
            at_ceiling_s=goal * bench_roofline.GOAL_MATMUL_FRACTION,
        )

    # shipped 8 ms, without the norms 6 ms, the dots alone 5 ms (+ 0.5 ms transc.), goal 6.5 ms
    text = verdict(8e-3, 6e-3, 5e-3, 6.5e-3)
    assert text.startswith(" What stands between is mostly the 2 ms of kernels between the dots")
    assert "the goal leaves them 25% of the time they take now" in text
    assert "leaves the rest of the pass 1.5 ms (its transcendentals need 500 µs" in text
    assert "against the 3 ms it takes now" in text
    assert f"({bench_roofline.GOAL_MATMUL_FRACTION * 6.5 / 5:.1%};" in text
    # the dots alone and the transcendentals at their ceiling over the goal
    text = verdict(8e-3, 6e-3, 5e-3, 5.2e-3)
    assert "What stands between" not in text and "leaves them" not in text
    assert "no rewrite of them alone could meet the goal" in text
    assert "that is 5.5 ms, more than the goal's 5.2 ms" in text
    assert "(from the fastest repeat: 5 ms against 5.2 ms)" in text
    # the norms deleted would fit, the dots alone with the transcendentals would not
    text = verdict(8e-3, 5.1e-3, 5e-3, 5.2e-3)
    assert "leaves them" not in text and "no rewrite of them alone" not in text
    assert "no rewrite of the kernels between the dots could meet the goal" in text
    # a noisy run with the ablation slower than the pass: no share of a negative time
    assert "leaves them" not in verdict(6e-3, 6.2e-3, 5e-3, 6.5e-3)
    assert verdict(6e-3, 5e-3, 4e-3, 6.5e-3) == ""  # the goal met


def test_library_variants_compile_the_dots_without_ynnpack_and_compare_the_floats() -> None:
    w = jax.random.normal(jax.random.PRNGKey(0), (512, 48))
    x = jax.random.normal(jax.random.PRNGKey(1), (128, 512))
    variants = bench_roofline.library_variants({"dot": (lambda a, b: a @ b, (x, w))})
    assert set(variants) == {(setting, "dot") for setting in bench_roofline.OTHER_LIBRARIES}
    default_text = jax.jit(lambda a, b: a @ b).lower(x, w).compile().as_text()
    assert "ynn_fusion" in default_text  # the pinned default hands the dot to YNNPACK
    for compiled, same in variants.values():
        assert "ynn_fusion" not in compiled.as_text()  # the option reached the compiler
        assert jnp.allclose(compiled(x, w), x @ w, rtol=1e-5, atol=1e-3)
        # another kernel sums 512 products in another order: some of 6 144 outputs round apart
        assert same is False
    # a program with neither dots nor reductions compiles to the same kernels: its floats stay
    exp_variants = bench_roofline.library_variants({"exp": (jnp.exp, (x,))})
    assert all(same is True for _, same in exp_variants.values())


def test_shape_timers_hand_their_options_to_the_compiler() -> None:
    br = bench_roofline
    shape = br.DotShape((4, 8), (8, 2), (((1,), (0,)), ((), ())))
    with pytest.raises(Exception, match="not a valid enum value"):
        br.shape_timers(shape, {br.YNN_KINDS_OPTION: "LIBRARY_FUSION_TYPE_NONSENSE"})


def _libraries(alone: dict, whole: dict, plan: dict) -> dict:
    """``library_lines``' input: the default's and each other setting's medians (s)."""
    from common import Timing

    br = bench_roofline
    times = {br.ABLATION_DOTS_ALONE: alone, br.PASS_AS_SHIPPED: whole, br.RAYTOLD_PLAN: plan}
    default = {name: Timing([t[br.DEFAULT_LIBRARIES]], [0.0]) for name, t in times.items()}
    return {
        "default": default,
        "timed": {
            (s, name): Timing([t[s]], [0.0])
            for name, t in times.items()
            for s in br.OTHER_LIBRARIES
        },
        "same": {(s, name): False for name in times for s in br.OTHER_LIBRARIES},
        "plan": "RAY-TOLD plan (α = 0.2)",
    }


def test_library_lines_and_verdict_name_the_kernels_that_stand_between() -> None:
    br = bench_roofline
    reduce_only, no_ynn = br.OTHER_LIBRARIES
    d = br.DEFAULT_LIBRARIES

    def times(default: float, a: float, b: float) -> dict:
        return {d: default, reduce_only: a, no_ynn: b}

    def verdict(shipped: float, libs: dict) -> str:  # goal 6 ms; transcendentals 0.5 ms
        return br.library_verdict(
            shipped_s=shipped, at_ceiling_s=3e-3, transcendentals_s=0.5e-3, libraries=libs
        )

    # shipped 8 ms; XLA's own dots 4 / 4.5 ms; no whole pass within the goal
    libs = _libraries(
        times(5e-3, 4e-3, 4.5e-3), times(8e-3, 6.5e-3, 7e-3), times(20e-3, 16e-3, 25e-3)
    )
    libs["same"][no_ynn, br.PASS_AS_SHIPPED] = True
    table = "\n".join(br.library_lines(3e-3, libs))
    assert (
        "| RAY-TOLD plan (α = 0.2) | 20 ms | 16 ms (1.25x); floats move | "
        "25 ms (0.80x); floats move |" in table
    )
    assert f"| {br.ABLATION_DOTS_ALONE} | 60.0% / 60.0% | 75.0% / 75.0%; floats move |" in table
    assert "| 46.2% / 46.2%; floats move | 42.9% / 42.9%; same floats |" in table
    text = verdict(8e-3, libs)
    assert (
        f"under *{reduce_only}* the dots alone take 4 ms (75.0%) and the whole pass 6.5 ms (46.2%)"
        in text
    )
    assert "the model's matmul shapes do not bind the goal" in text
    assert "the pass's transcendentals at their ceiling take 4.5 ms, within the goal's 6 ms" in text
    assert "YNNPACK's dots, which took this chain 5 ms, and the work between the dots." in text
    assert "No setting brings the whole pass to the goal; the fastest is " in text
    assert f"*{reduce_only}* (the RAY-TOLD plan 16 ms, 1.25x the default's speed)." in text
    assert "moves RAY-TOLD's floats: its plans would no longer match" in text
    # the shipped dots already as fast as XLA's own: only the work between them is named
    libs["default"][br.ABLATION_DOTS_ALONE].seconds[:] = [4e-3]
    assert "stands between the pass and its goal is the work between the dots." in verdict(
        8e-3, libs
    )
    libs["default"][br.ABLATION_DOTS_ALONE].seconds[:] = [5e-3]
    # no setting meets the goal, and the fastest keeps the plan's floats
    libs["same"][reduce_only, br.RAYTOLD_PLAN] = True
    assert verdict(8e-3, libs).endswith(f"RAY-TOLD's floats stay the same under *{reduce_only}*.")
    # the pass meets the goal under both settings; under one the plan keeps its floats
    libs = _libraries(
        times(5e-3, 4e-3, 4.5e-3), times(8e-3, 5.9e-3, 5.5e-3), times(20e-3, 16e-3, 25e-3)
    )
    libs["same"][no_ynn, br.RAYTOLD_PLAN] = True
    text = verdict(8e-3, libs)
    assert (
        f"The pass meets the goal under *{reduce_only}* (the RAY-TOLD plan 16 ms, 1.25x the "
        f"default's speed) and under *{no_ynn}* (the RAY-TOLD plan 25 ms, 0.80x" in text
    )
    assert text.endswith(f"RAY-TOLD's floats stay the same under *{no_ynn}*.")
    assert ". Either option applies to the whole plan program;" in text
    # ... and under one setting, with the plan's floats moving
    libs["same"][no_ynn, br.RAYTOLD_PLAN] = False
    libs["timed"][no_ynn, br.PASS_AS_SHIPPED].seconds[:] = [6.5e-3]
    text = verdict(8e-3, libs)
    assert f"The pass meets the goal under *{reduce_only}* (the RAY-TOLD plan 16 ms" in text
    assert f"and under *{no_ynn}*" not in text and "which would all be remade." in text
    assert ". The option applies to the whole plan program and moves" in text
    # the dots alone fit, but not with the transcendentals: the same test as ablation_verdict's
    libs = _libraries(
        times(7e-3, 5.7e-3, 7e-3), times(9e-3, 8e-3, 8.5e-3), times(20e-3, 19e-3, 21e-3)
    )
    text = verdict(9e-3, libs)
    assert "do not bind" not in text
    assert "Under no kernel library do the dots alone and the pass's transcendentals" in text
    # a noisy run: the dots alone miss the goal, yet a whole pass meets it; both are said
    libs["timed"][reduce_only, br.PASS_AS_SHIPPED].seconds[:] = [5.8e-3]
    text = verdict(9e-3, libs)
    assert "Under no kernel library" in text and "The pass meets the goal under" in text
    assert verdict(5e-3, libs) == ""  # the shipped pass meets the goal
