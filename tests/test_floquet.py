"""The gait's stability analysis on systems with known answers: the stride-map fit of `stability` on a known
linear map and a forced oscillator in MuJoCo, the section chart and Newton shooting of `section_map` on a
closed-chain oscillator, and the two estimators against each other on the shipped gait."""

import numpy as np
import pytest
import scipy.linalg


def test_the_stride_map_fit_recovers_a_known_linear_map():
    """`stability.fit_stride_map` on deviations that a known 6-d linear map (a damped rotation pair, two real
    modes, two fast ones) carries from stride to stride, observed through a random 10-d embedding."""
    from hzd_mjx.evaluate import stability

    rng = np.random.default_rng(5)
    angle = 0.6
    block = 0.86 * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    matrix = scipy.linalg.block_diag(block, np.diag([0.7, -0.5, 0.2, 0.1]))
    basis = rng.standard_normal((10, 6))
    runs, strides = 12, 10
    latent = np.zeros((runs, strides, 6))
    latent[:, 0] = rng.standard_normal((runs, 6))
    for k in range(1, strides):
        latent[:, k] = latent[:, k - 1] @ matrix.T
    reference = rng.standard_normal((strides, 10))
    data = stability.StrideData(reference, reference + latent @ basis.T, 0, ())
    fit = stability.fit_stride_map(data, energy=1.0 - 1e-12, max_rank=6)
    found = sorted(abs(complex(*m)) for m in fit["multipliers"])
    np.testing.assert_allclose(found, sorted(np.abs(np.linalg.eigvals(matrix))), atol=1e-6)
    assert fit["max_abs"] == pytest.approx(0.86, abs=1e-6) and fit["fit_residual"] < 1e-8
    measured = stability.decay_factor(data)["factor_per_stride"]
    assert 0.7 < measured < 0.9  # the slowest mode's 0.86 dominates the norm's decay


# How far one push seed's stride-map fit lies from another's: over five seeds of 16 pushes at 0.5 m/s the fits
# of the policy shipped before the recipe spread over 0.768-0.834 (benchmarks/RESULTS.md, floquet_stability.py).
FIT_SPREAD = 0.07


@pytest.mark.slow
def test_the_shipped_gaits_full_state_multiplier_agrees_with_the_stride_map_measured_from_pushes():
    """The shipped policy at 0.5 m/s: the full-state finite-difference map (chart on the constraint
    manifold, fixed point within tolerance) and the stride map fitted to 8 small pushes (10-20 N, 0.1 s) give
    the same largest |multiplier| to within FIT_SPREAD, below 1 (stable), and the pushes' deviations shrink."""
    import pathlib

    from hzd_mjx import checkpoint, config as config_lib
    from hzd_mjx.evaluate import stability, suite

    shipped = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"
    theta, config_dict, _ = checkpoint.load_params(shipped)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    analysis = stability.gait_floquet(np.asarray(theta), config, speed=0.5,
                                      settings=stability.FloquetSettings(check_steps=False))
    assert analysis["converged"] and analysis["residual"] < stability.RESIDUAL_TOL, analysis["residual"]
    data = stability.record_strides(np.asarray(theta), config, stability.StrideExperiment(num_runs=8, num_strides=10))
    assert not np.isnan(data.pushed).any()
    fit, measured = stability.fit_stride_map(data), stability.decay_factor(data)["factor_per_stride"]
    assert analysis["max_abs"] < 1.0 and fit["max_abs"] < 1.0 and measured < 1.0
    assert abs(analysis["max_abs"] - fit["max_abs"]) < FIT_SPREAD, (analysis["max_abs"], fit["max_abs"])


def test_the_stride_map_fit_on_a_forced_damped_oscillator_simulated_in_mujoco():
    """Validation in MuJoCo: a mass on a spring and damper (a slide joint's stiffness and damping), forced by
    F cos(w t); its stroboscopic map at the forcing period T has the multipliers exp(lambda T) of
    lambda = -c / 2m +- i sqrt(k/m - (c / 2m)^2). Runs from perturbed starts, sampled once a period, fitted as
    the walking gait's strides are (`stability.fit_stride_map`)."""
    import mujoco

    from hzd_mjx.evaluate import stability

    mass, stiffness, damping, force, omega, dt = 1.0, 40.0, 0.6, 2.0, 5.0, 1e-4
    xml = f"""<mujoco><option timestep="{dt}" integrator="RK4" gravity="0 0 0"/>
      <worldbody><body><joint name="x" type="slide" axis="1 0 0" stiffness="{stiffness}" damping="{damping}"/>
      <geom type="sphere" size="0.1" mass="{mass}" contype="0" conaffinity="0"/></body></worldbody>
      <actuator><motor joint="x" gear="1"/></actuator></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    period = 2 * np.pi / omega
    steps = int(round(period / dt))
    rng = np.random.default_rng(1)

    def strides(x0, v0, count):
        data = mujoco.MjData(model)
        data.qpos[0], data.qvel[0] = x0, v0
        samples = [[x0, v0]]
        for _ in range(count):
            for _ in range(steps):
                data.ctrl[0] = force * np.cos(omega * data.time)
                mujoco.mj_step(model, data)
            samples.append([data.qpos[0], data.qvel[0]])
        return np.array(samples)

    reference = strides(0.0, 0.0, 6)
    pushed = np.stack([strides(*rng.normal(0, 0.05, 2), 6) for _ in range(4)])
    fit = stability.fit_stride_map(stability.StrideData(reference, pushed, 0, ()), energy=1.0 - 1e-12, max_rank=2)
    rate = damping / (2 * mass)
    frequency = np.sqrt(stiffness / mass - rate ** 2)
    expected = np.exp((-rate + 1j * frequency) * period)
    found = [complex(*m) for m in fit["multipliers"]]
    assert fit["rank"] == 2
    assert abs(found[0] - expected) < 1e-3 or abs(found[0] - np.conj(expected)) < 1e-3, (found, expected)
    assert abs(fit["max_abs"] - np.exp(-rate * period)) < 1e-3


def _chained_oscillator(dt: float):
    """A floating base welded to the world carrying two sliders on one axis, tied by a joint equality (x1 =
    x2, a closed chain), each with a spring and damper; a motor forces slider 1. As one coordinate x:
    mass m1 + m2, stiffness k1 + k2, damping c1 + c2."""
    import mujoco

    xml = f"""<mujoco><option timestep="{dt}" integrator="RK4" gravity="0 0 0"/>
      <worldbody><body name="base"><freejoint/><geom type="box" size="0.1 0.1 0.1" mass="5" contype="0" conaffinity="0"/>
        <body><joint name="x1" type="slide" axis="1 0 0" stiffness="30" damping="0.4"/>
          <geom type="sphere" size="0.05" mass="0.6" contype="0" conaffinity="0"/></body>
        <body><joint name="x2" type="slide" axis="1 0 0" stiffness="10" damping="0.2"/>
          <geom type="sphere" size="0.05" mass="0.4" contype="0" conaffinity="0"/></body></body></worldbody>
      <equality><weld body1="base" solref="0.001 1"/><joint joint1="x1" joint2="x2" solref="0.001 1"/></equality>
      <actuator><motor joint="x1" gear="1"/></actuator></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml), (1.0, 40.0, 0.6)


def test_the_section_chart_keeps_a_closed_chain_closed_and_inverts_itself():
    """The chart's tangent directions respect the constraints: the welded base and the tied sliders leave
    one position and one velocity coordinate, a charted state keeps x1 = x2 to the projection's tolerance,
    and coordinates(state(z)) = z."""
    import mujoco

    from hzd_mjx.evaluate import section_map

    model, _ = _chained_oscillator(5e-4)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    chart = section_map.SectionChart(model, data.qpos, data.qvel, np.zeros(1), memory=np.zeros(0, int))
    assert chart.sizes == (1, 1, 0)
    z = np.array([0.03, -0.2])
    qpos, qvel, _ = chart.state(z)
    x1, x2 = qpos[7], qpos[8]
    assert abs(x1 - x2) < 1e-9 and abs(abs(x1) - 0.03 / np.sqrt(2)) < 1e-9
    assert np.allclose(qpos[:7], data.qpos[:7]) and abs(qvel[6] - qvel[7]) < 1e-12
    np.testing.assert_allclose(chart.coordinates(qpos, qvel, np.zeros(1)), z, atol=1e-9)
    with pytest.raises(ValueError, match="free joint"):
        section_map.SectionChart(mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1'/></body></worldbody></mujoco>"),
            np.zeros(1), np.zeros(1), np.zeros(1), memory=np.zeros(0, int))


def test_newton_shooting_on_a_forced_oscillator_with_a_closed_chain_simulated_in_mujoco():
    """Validation of the full-state machinery (chart, projection, Newton shooting, stencil differences): the
    stroboscopic map of the chained oscillator, forced by F cos(w t), from a start far off its periodic
    orbit. Newton finds the orbit (residual far below the gait's tolerance) and the multipliers are
    exp(lambda T), lambda = -c / 2m +- i sqrt(k/m - (c / 2m)^2), within 1e-3."""
    import mujoco

    from hzd_mjx.evaluate import section_map

    dt, force, omega = 5e-4, 2.0, 5.0
    model, (mass, stiffness, damping) = _chained_oscillator(dt)
    period_steps = int(round(2 * np.pi / omega / dt))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    chart = section_map.SectionChart(model, data.qpos, data.qvel, np.zeros(1), memory=np.zeros(0, int))

    def stride_map(points):
        images = []
        for z in np.atleast_2d(points):
            qpos, qvel, fs = chart.state(z)
            run = mujoco.MjData(model)
            run.qpos[:], run.qvel[:] = qpos, qvel
            for _ in range(period_steps):
                run.ctrl[0] = force * np.cos(omega * run.time)
                mujoco.mj_step(model, run)
            images.append(chart.coordinates(run.qpos, run.qvel, fs))
        return np.array(images)

    shot = section_map.newton_fixed_point(stride_map, np.zeros(2), np.array([1e-3, 1e-2]), tol=1e-9)
    assert shot.converged and shot.residual < 1e-9 and shot.history[0] > 1e-3, shot.history
    values = section_map.sorted_eigen(shot.jacobian)[0]
    rate = damping / (2 * mass)
    expected = np.exp((-rate + 1j * np.sqrt(stiffness / mass - rate ** 2)) * 2 * np.pi / omega)
    assert min(abs(values[0] - expected), abs(values[0] - np.conj(expected))) < 1e-3, (values, expected)
    assert abs(abs(values[0]) - np.exp(-rate * 2 * np.pi / omega)) < 1e-3
    check = section_map.step_check(stride_map, shot.z, np.array([1e-3, 1e-2]), shot.jacobian)
    assert check["max_difference"] < 1e-4 and check["max_abs_spread"] < 1e-4
