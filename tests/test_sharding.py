"""Batches split across devices: on 4 emulated CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``, set before JAX starts, so in a
subprocess) the sharded sweep, fitting loss and gradient equal the unsharded ones."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from jax.sharding import Mesh

import muscle_jax as mj
from muscle_jax import cli

ROOT = Path(__file__).resolve().parents[1]

#: Runs on 4 emulated devices and saves sharded and unsharded results side by side.
SCRIPT = textwrap.dedent(
    """
    import sys

    import jax
    import jax.numpy as jnp
    import numpy as np

    import fitting
    import muscle_jax as mj
    from fitting.optimize import _value_and_grad, evaluate
    from fitting.transforms import make_transform
    from muscle_jax.params import params_to_values

    assert len(jax.devices()) == 4, jax.devices()
    out = {}
    mesh = mj.batch_mesh()
    dt = 5e-4

    # sweep over 6 protocols (padded to 8), and over 3 zipped parameter sets and protocols
    # (fewer than the devices: padded to 4).
    p = mj.load_params(None, model="mh")
    ramps = [mj.Ramp(v, duration=0.05, after=0.02) for v in (-60.0, -27.0, -8.0, 4.0, 8.0)]
    t_end = max(r.t_end for r in ramps)
    isokinetic = [mj.isokinetic(r, t_end=t_end) for r in ramps]
    reference = mj.isometric(float(isokinetic[1].l_m[-1]), stim_off=0.2, t_end=t_end)
    protocols = mj.stack(isokinetic + [reference])
    three = mj.Params(
        jax.tree_util.tree_map(lambda x: jnp.full(3, x), p.muscle),
        jax.tree_util.tree_map(lambda x: jnp.full(3, x), p.history),
    )
    three = three._replace(history=three.history._replace(T_ec=jnp.asarray([-8.0, -6.0, -3.0])))
    cases = {
        "protocols": (p, protocols),
        "both": (three, jax.tree_util.tree_map(lambda x: x[1:4], protocols)),
    }
    for over, (params, protos) in cases.items():
        plain = mj.sweep("mh", params, protos, over=over, dt=dt)
        split = mj.sweep("mh", params, protos, over=over, dt=dt, mesh=mesh)
        out[f"sweep_{over}_plain"] = np.asarray(plain.F)
        out[f"sweep_{over}_split"] = np.asarray(split.F)
        out[f"sweep_{over}_devices"] = np.asarray(len(split.F.sharding.device_set))

    # A second sharded sweep of the same shapes, with new values, compiles nothing.
    compiles = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **_: compiles.append(event)
        if event == "/jax/core/compile/backend_compile_duration"
        else None
    )
    again = mj.sweep("mh", p._replace(muscle=p.muscle._replace(F_o=12.0)), protocols, dt=dt,
                     mesh=mesh)
    jax.block_until_ready(again.F)
    out["recompiles"] = np.asarray(len(compiles))

    # The fitting loss and its gradient as fitting.fit evaluates them: 5 trials of three
    # subjects (padded to 8), two starts.
    data = mj.select_trials(
        mj.load_dataset("data/rat_gm"),
        ["m1_ramp_-60", "m1_ramp_-27", "m2_ramp_8", "m3_ramp_-8", "m1_fig4_slow"],
    )
    batches = fitting.make_batches(data, p)
    out["bucket_sizes"] = np.asarray([len(b.ids) for b in batches])
    free = ("T_ec", "T_co")
    start = [params_to_values(p)[k] for k in free]
    transform = make_transform(free, start)
    z = np.asarray(transform.to_z(start))
    Z = jnp.asarray(np.stack([z, z + 0.2]))
    for name, m in (("plain", None), ("split", mesh)):
        f, g = _value_and_grad(
            Z, params=p, batches=batches, model="mh", transform=transform, dt=dt, mesh=m
        )
        out[f"loss_{name}"], out[f"grad_{name}"] = np.asarray(f), np.asarray(g)
        # The final evaluation of a fit: loss, force errors and the Gauss-Newton uncertainty.
        r = evaluate("mh", p, batches, free, dt=dt, mesh=m)
        out[f"evaluation_{name}"] = np.asarray(
            [r.loss, r.rmse_N, *r.per_trial_rmse_N.values(), *r.uncertainty.stderr.values()]
        )

    try:
        mj.sweep("mh", p, protocols, dt=dt, mesh=jax.sharding.Mesh(jax.devices(), ("data",)))
    except mj.MuscleJaxError as exc:
        out["wrong_axis_error"] = np.asarray(str(exc))
    np.savez(sys.argv[1], **out)
    """
)


def run_script(script: str, argument, env: dict) -> str:
    """Run ``script`` in a fresh Python process (JAX's devices are fixed when it starts) with
    ``argument`` and ``env``; its standard output."""
    done = subprocess.run(
        [sys.executable, "-c", script, str(argument)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    path = tmp_path_factory.mktemp("sharding") / "results.npz"
    run_script(SCRIPT, path, dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4"))
    with np.load(path) as data:
        return dict(data)


@pytest.mark.parametrize(("over", "n"), [("protocols", 6), ("both", 3)])
def test_sharded_sweep_equals_unsharded(results, over, n):
    plain, split = results[f"sweep_{over}_plain"], results[f"sweep_{over}_split"]
    assert split.shape == plain.shape == (n, plain.shape[1])
    np.testing.assert_allclose(split, plain, rtol=1e-12, atol=1e-12)
    assert int(results[f"sweep_{over}_devices"]) == 4


def test_sharded_loss_and_gradient_equal_unsharded(results):
    assert list(results["bucket_sizes"]) == [5]
    np.testing.assert_allclose(results["loss_split"], results["loss_plain"], rtol=1e-12)
    np.testing.assert_allclose(results["grad_split"], results["grad_plain"], rtol=1e-12)
    assert np.all(np.abs(results["grad_plain"]) > 0)
    assert results["loss_plain"][0] != results["loss_plain"][1]


def test_a_sharded_final_evaluation_equals_the_unsharded_one(results):
    plain, split = results["evaluation_plain"], results["evaluation_split"]
    assert plain.shape == (2 + 5 + 2,) and np.all(np.isfinite(plain)) and np.all(plain > 0)
    np.testing.assert_allclose(split, plain, rtol=1e-10)


def test_a_second_sharded_sweep_compiles_nothing(results):
    assert int(results["recompiles"]) == 0


def test_a_mesh_without_a_batch_axis_is_refused(results):
    message = str(results["wrong_axis_error"])
    assert "'data'" in message and "'batch'" in message


def test_the_command_splits_no_batch_on_one_device():
    assert mj.sharding.split_mesh(10**6) is None


def test_mesh_checks_on_one_device(default_params):
    protocol = mj.isokinetic(mj.Ramp(-27.0))
    with pytest.raises(mj.MuscleJaxError, match=r"jax\.sharding\.Mesh"):
        mj.sweep("h", default_params["h"], mj.stack([protocol]), mesh="batch")
    with pytest.raises(mj.MuscleJaxError, match="available"):
        mj.batch_mesh(1000)
    mesh = mj.batch_mesh(1)
    assert isinstance(mesh, Mesh) and mesh.axis_names == ("batch",)


#: One CPU device per core asked for by the library and by the command (3, more than this
#: machine's cores: JAX emulates them all the same), then a clash with JAX's devices.
CORES_SCRIPT = textwrap.dedent(
    """
    import json
    import sys

    import muscle_jax as mj
    from muscle_jax import cli

    assert mj.use_cpu_cores(3) == 3
    import jax

    out = {"devices": len(jax.devices())}
    out["again"] = mj.use_cpu_cores(3)
    per = mj.sharding.MIN_CONTRACTIONS_PER_DEVICE
    out["split_below"] = mj.sharding.split_mesh(3 * per - 1) is None
    out["split_at"] = mj.sharding.split_mesh(3 * per).shape["batch"]
    try:
        mj.use_cpu_cores(2)
    except mj.MuscleJaxError as exc:
        out["clash"] = str(exc)
    folder = sys.argv[1]
    out["split_status"] = cli.main(
        ["sweep", "--model", "mh", "--velocities", "-60,-27,8", "--dt", "5e-4",
         "--out", folder + "/split", "--cores", "3", "--no-cache"]
    )
    out["clash_status"] = cli.main(
        ["sweep", "--model", "mh", "--velocities", "-60,-27,8", "--dt", "5e-4",
         "--out", folder + "/clash", "--cores", "2", "--no-cache"]
    )
    print(json.dumps(out))
    """
)


def test_use_cpu_cores_splits_the_command_across_cores(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = json.loads(run_script(CORES_SCRIPT, tmp_path, env).strip().splitlines()[-1])
    assert out["devices"] == 3 and out["again"] == 3
    assert out["split_below"] and out["split_at"] == 3
    assert "already started with 3 CPU device(s)" in out["clash"]
    assert out["split_status"] == 0 and out["clash_status"] == 2
    assert not (tmp_path / "clash").exists()
    # The same sweep on this process's one device, through the same command.
    status = cli.main(
        [
            "sweep",
            "--model",
            "mh",
            "--velocities",
            "-60,-27,8",
            "--dt",
            "5e-4",
            "--out",
            str(tmp_path / "one"),
            "--no-cache",
        ]
    )
    assert status == 0
    split = np.genfromtxt(tmp_path / "split" / "sweep.csv", delimiter=",", names=True)
    one = np.genfromtxt(tmp_path / "one" / "sweep.csv", delimiter=",", names=True)
    # The CSV holds 10 significant digits: sharded and unsharded forces agree to about 1e-12.
    for name in one.dtype.names:
        np.testing.assert_allclose(split[name], one[name], rtol=1e-9, atol=0)


@pytest.mark.parametrize("n", [0, -1, 1.5, True])
def test_use_cpu_cores_refuses_a_bad_count(n):
    with pytest.raises(mj.MuscleJaxError, match="positive integer"):
        mj.use_cpu_cores(n)
