"""The walking task's control tick for one robot, compiled with numba: the host twin of `hzd/` and `task/`.

Each module mirrors its JAX namesake one for one and computes the same equations in the same order:

    frames       hzd/frames.py        pelvis roll, pitch, yaw, their rates, heading-frame velocity
    bezier       hzd/bezier.py        Eq. (2) and its derivative
    symmetry     hzd/symmetry.py      role coordinates, the role swap, the mirror T (Eq. 11)
    regulators   hzd/regulators.py    foot placement (Eqs. 4, 5), torso (Eqs. 6, 7), ankle (Eq. 8)
    pd           hzd/pd.py            the PD torque
    params       hzd/params.py        decoding the policy's outputs (Eqs. 9, 10)
    policy       hzd/policy.py        input normalisation and the MLP
    controller   hzd/controller.py    one controller tick: swap, policy, mid-step capture, targets
    observation  task/observation.py  the robot state from MuJoCo's arrays
    episode      task/episode.py      the command and push schedules
    noise        task/noise.py        the policy inputs' observation noise (counter-based, the same bits)
    latency      task/latency.py      the control history a delayed tick's physics steps apply
    termination  task/termination.py  Eq. (15)
    reward       task/reward.py       Eqs. (13, 14) and the step terms
    core         task/core.py         one robot's whole tick, composed from the above

plus `state` (the packed state and scratch rows: named fields, one list each). The constants both twins
use (signs, the Bezier degree and binomials, role order, mirror signs) are defined once in `hzd/` and
read from there. Nothing here imports MuJoCo: `backends/native_loops.py` runs these functions over a
batch and steps MuJoCo between ticks. The kernel computes in float64 (the network in float32, the step
clock in float32 as the JAX tick), so the twins agree to float32 rounding (tests/test_kernel_parity.py,
tests/test_native_kernel.py).

Conventions (docs/native_kernel.md): arrays are float64 views, results go into `out` arguments or the
scratch row; the functions are inlined into `core.tick_one`; they take the configuration's scalars
(`core.KernelConfig`, `cfg`) and the arrays they read, and a function given a struct that holds arrays
reads its fields at its top, before any branch or loop.
"""

from hzd_mjx.kernel import numba_cache

numba_cache.install()
