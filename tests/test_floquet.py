"""Floquet multipliers of return maps with known answers: linear maps and two hybrid systems."""

import numpy as np
import pytest
import scipy.linalg

from hzd_mjx.evaluate.floquet import floquet_multipliers, jacobian, refine_fixed_point


def _linear_map(eigen_block: np.ndarray, x_star: np.ndarray, seed: int = 0):
    """x -> x* + A (x - x*), A similar to `eigen_block` through a random well-conditioned basis."""
    rng = np.random.default_rng(seed)
    basis = np.eye(len(x_star)) + 0.3 * rng.standard_normal((len(x_star), len(x_star)))
    matrix = basis @ eigen_block @ np.linalg.inv(basis)
    return matrix, (lambda x: x_star + matrix @ (x - x_star))


def _sorted(values):
    values = np.asarray(values, complex)
    return values[np.lexsort((values.imag, values.real))]


def test_linear_map_with_a_complex_pair():
    r, angle = 0.8, 0.6
    block = scipy.linalg.block_diag([[r * np.cos(angle), -r * np.sin(angle)], [r * np.sin(angle), r * np.cos(angle)]], 0.3, -0.5)
    x_star = np.array([1.0, -2.0, 0.5, 3.0])
    _, return_map = _linear_map(block, x_star)
    result = floquet_multipliers(return_map, x_star, eps=1e-3)
    expected = [r * np.exp(1j * angle), r * np.exp(-1j * angle), 0.3, -0.5]
    np.testing.assert_allclose(_sorted(result.multipliers), _sorted(expected), atol=1e-9)
    assert result.max_abs == pytest.approx(0.8) and result.stable
    assert result.residual < 1e-12
    assert np.all(np.diff(np.abs(result.multipliers)) <= 1e-12)  # sorted by decreasing magnitude
    summary = result.to_json()
    assert summary["floquet_max_abs"] == pytest.approx(0.8) and len(summary["multipliers"]) == 4


def test_unstable_map_is_reported_unstable():
    _, return_map = _linear_map(np.diag([1.2, 0.5]), np.zeros(2), seed=1)
    result = floquet_multipliers(return_map, np.zeros(2))
    assert result.max_abs == pytest.approx(1.2) and not result.stable


def test_refinement_by_iteration_finds_the_fixed_point():
    x_star = np.array([0.3, -0.7, 1.1])
    _, return_map = _linear_map(np.diag([0.6, -0.4, 0.2]), x_star, seed=2)
    start = x_star + np.array([0.2, -0.1, 0.3])
    unrefined = floquet_multipliers(return_map, start)
    assert unrefined.residual > 0.01  # not a fixed point: the residual says so
    result = floquet_multipliers(return_map, start, refine_iters=200)
    np.testing.assert_allclose(result.x_star, x_star, atol=1e-9)
    assert result.residual < 1e-9
    np.testing.assert_allclose(_sorted(result.multipliers), _sorted([0.6, -0.4, 0.2]), atol=1e-9)


def test_per_coordinate_eps_on_a_nonlinear_map():
    # P(x) = (x0^2, 10 sin(x1 / 10) + x0): DP = [[2 x0, 0], [1, cos(x1 / 10)]].
    def return_map(x):
        return np.array([x[0] ** 2, 10.0 * np.sin(x[1] / 10.0) + x[0]])

    x = np.array([0.5, 1.0])
    expected = np.array([[1.0, 0.0], [1.0, np.cos(0.1)]])
    np.testing.assert_allclose(jacobian(return_map, x, eps=np.array([1e-4, 1e-2])), expected, atol=1e-7)
    with pytest.raises(ValueError, match="eps"):
        jacobian(return_map, x, eps=0.0)


def test_a_batched_map_gives_the_same_jacobian_in_one_call():
    calls = []

    def batched_map(x):  # (2,) -> (2,) and (m, 2) -> (m, 2): the nonlinear map above, row by row
        calls.append(x.shape)
        points = np.atleast_2d(x)
        images = np.stack([points[:, 0] ** 2, 10.0 * np.sin(points[:, 1] / 10.0) + points[:, 0]], axis=1)
        return images if x.ndim == 2 else images[0]

    x, eps = np.array([0.5, 1.0]), np.array([1e-4, 1e-2])
    one_by_one = jacobian(batched_map, x, eps)
    calls.clear()
    np.testing.assert_array_equal(jacobian(batched_map, x, eps, batched=True), one_by_one)
    assert calls == [(4, 2)]
    result = floquet_multipliers(batched_map, x, eps, batched=True)
    np.testing.assert_allclose(sorted(result.multipliers.real), sorted([1.0, np.cos(0.1)]), atol=1e-6)


def test_map_errors_are_clear():
    with pytest.raises(ValueError, match="shape"):
        floquet_multipliers(lambda x: x[:1], np.zeros(2))
    with pytest.raises(ValueError, match="non-finite"):
        floquet_multipliers(lambda x: x * np.nan, np.ones(2))


def _rk4(f, x, h, steps):
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def test_time_triggered_hybrid_oscillator():
    """A damped oscillator that runs for a fixed step time T and is then reset, x+ = R x- + r (the
    structure of the paper's gait: a time-based phase, a leg swap at tau = 1). Sampled at the start
    of each step, P(x) = R expm(A T) x + r, whose multipliers are eig(R expm(A T))."""
    omega, zeta, step_time = 2 * np.pi * 1.3, 0.2, 0.35
    A = np.array([[0.0, 1.0], [-omega**2, -2 * zeta * omega]])
    R = np.array([[-0.9, 0.1], [0.0, -0.7]])  # a swap-like reset with loss
    r = np.array([0.05, 0.4])

    def return_map(x):
        return R @ _rk4(lambda y: A @ y, x, step_time / 700, 700) + r

    flow = scipy.linalg.expm(A * step_time)
    x_star = np.linalg.solve(np.eye(2) - R @ flow, r)
    result = floquet_multipliers(return_map, x_star + 0.01, eps=1e-4, refine_iters=100)
    np.testing.assert_allclose(result.x_star, x_star, atol=1e-8)
    np.testing.assert_allclose(_sorted(result.multipliers), _sorted(np.linalg.eigvals(R @ flow)), atol=1e-6)


def test_state_triggered_bouncing_ball_with_a_kick():
    """A ball under gravity bounces off the floor with restitution e and a kick c: just after impact,
    the upward speed s maps to s' = e s + c, so the fixed point is c / (1 - e) and the multiplier e.
    The flight is integrated numerically and the impact located by crossing detection."""
    g, restitution, kick, h = 9.81, 0.6, 1.2, 1e-4

    def return_map(state):
        position, velocity = 0.0, float(state[0])
        while True:
            new_position = position + h * velocity - 0.5 * g * h * h
            new_velocity = velocity - g * h
            if new_position < 0.0 and new_velocity < 0.0:
                # Exact crossing inside this step of the quadratic flight, by Newton from the chord.
                tc = h * position / (position - new_position)
                for _ in range(5):
                    tc -= (position + velocity * tc - 0.5 * g * tc * tc) / (velocity - g * tc)
                impact_velocity = velocity - g * tc
                return np.array([restitution * abs(impact_velocity) + kick])
            position, velocity = new_position, new_velocity

    result = floquet_multipliers(return_map, np.array([2.0]), eps=1e-3, refine_iters=100)
    assert result.x_star[0] == pytest.approx(kick / (1 - restitution), abs=1e-6)
    assert result.multipliers[0].real == pytest.approx(restitution, abs=1e-6)
    assert result.stable
    _, residual = refine_fixed_point(return_map, np.array([2.0]), num_iters=0)
    assert residual == pytest.approx(abs(restitution * 2.0 + kick - 2.0), abs=1e-6)


def test_the_stride_map_fit_recovers_a_known_linear_map():
    """`decay.fit_stride_map` on deviations that a known 6-d linear map (a damped rotation pair, two real
    modes, two fast ones) carries from stride to stride, observed through a random 10-d embedding."""
    from hzd_mjx.evaluate import decay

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
    data = decay.StrideData(reference, reference + latent @ basis.T, 0, ())
    fit = decay.fit_stride_map(data, energy=1.0 - 1e-12, max_rank=6)
    found = sorted(abs(complex(*m)) for m in fit["multipliers"])
    np.testing.assert_allclose(found, sorted(np.abs(np.linalg.eigvals(matrix))), atol=1e-6)
    assert fit["max_abs"] == pytest.approx(0.86, abs=1e-6) and fit["fit_residual"] < 1e-8
    measured = decay.decay_factor(data)["factor_per_stride"]
    assert 0.7 < measured < 0.9  # the slowest mode's 0.86 dominates the norm's decay


# How far one push seed's stride-map fit lies from another's: over five seeds of 16 pushes at 0.5 m/s the fits
# of the policy shipped before the recipe spread over 0.768-0.834 (benchmarks/RESULTS.md, floquet_decay.py).
FIT_SPREAD = 0.07


@pytest.mark.slow
def test_the_shipped_gaits_full_state_multiplier_agrees_with_the_stride_map_measured_from_pushes():
    """Issue 25 on the shipped policy at 0.5 m/s: the full-state finite-difference map (chart on the constraint
    manifold, fixed point within tolerance) and the stride map fitted to 8 small pushes (10-20 N, 0.1 s) give
    the same largest |multiplier| to within FIT_SPREAD, below 1 (stable), and the pushes' deviations shrink."""
    import pathlib

    from hzd_mjx import checkpoint, config as config_lib
    from hzd_mjx.evaluate import decay, section_map, suite

    shipped = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"
    theta, config_dict, _ = checkpoint.load_params(shipped)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    analysis = section_map.gait_floquet(np.asarray(theta), config, speed=0.5, check_steps=False)
    assert analysis["converged"] and analysis["residual"] < section_map.RESIDUAL_TOL, analysis["residual"]
    data = decay.record_strides(np.asarray(theta), config, num_runs=8, speed=0.5, num_strides=10)
    assert not np.isnan(data.pushed).any()
    fit, measured = decay.fit_stride_map(data), decay.decay_factor(data)["factor_per_stride"]
    assert analysis["max_abs"] < 1.0 and fit["max_abs"] < 1.0 and measured < 1.0
    assert abs(analysis["max_abs"] - fit["max_abs"]) < FIT_SPREAD, (analysis["max_abs"], fit["max_abs"])


def test_the_stride_map_fit_on_a_forced_damped_oscillator_simulated_in_mujoco():
    """Validation in MuJoCo: a mass on a spring and damper (a slide joint's stiffness and damping), forced by
    F cos(w t); its stroboscopic map at the forcing period T has the multipliers exp(lambda T) of
    lambda = -c / 2m +- i sqrt(k/m - (c / 2m)^2). Runs from perturbed starts, sampled once a period, fitted as
    the walking gait's strides are (`decay.fit_stride_map`)."""
    import mujoco

    from hzd_mjx.evaluate import decay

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
    fit = decay.fit_stride_map(decay.StrideData(reference, pushed, 0, ()), energy=1.0 - 1e-12, max_rank=2)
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
