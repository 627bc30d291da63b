"""A ruckig input whose time-synchronized plan fails numerically (met in closed-loop evaluation) keeps streaming.

The state and target below are the executor's when ruckig raised "error in step 2 in dof: 5 for t sync"
during an evaluation episode; before the fix that RuckigError (not a RuntimeError) escaped the 500 Hz cycle.
"""

import numpy as np
import pytest
from ruckig import InputParameter, OutputParameter, Ruckig, RuckigError, Synchronization

from tp_wam_bridge.control.trajectory import JerkLimitedStream

Q = [-0.8172080618119105, 0.2175509004056291, 0.2191732393325116, 2.319175837658387, -0.1573238510814089,
     0.5819066111940785, -0.8170576734010939]
DQ = [-0.2737321280942789, -0.07166899479747506, 0.07424283653170351, -0.001555191500605807, 0.1189577197280698,
      -0.9714004931674839, 0.205683431496331]
DDQ = [-1.479078452300402, 2.4, -2.4, 2.4, -1.210900075236905, 4.233617560323218, 3.188088603729278]
TQ = [-0.8490639292127133, 0.2387905246193269, 0.2210847687247592, 2.326538990412507, -0.1418738645884099,
      0.5007238632355105, -0.7730688461944171]
TDQ = [0.1252042940986829, 0.1168645562012992, -0.1524182361150792, 0.06942496615793184, -0.021150806285015,
       0.2090022541188318, -0.1491003271613095]
VMAX, AMAX, JMAX = [1.0] * 7, [10.0] * 4 + [20.0] * 3, [200.0] * 4 + [400.0] * 3


def test_plain_ruckig_fails_on_this_input_with_time_sync():
    otg, inp, out = Ruckig(7, 0.002), InputParameter(7), OutputParameter(7)
    inp.current_position, inp.current_velocity, inp.current_acceleration = Q, DQ, DDQ
    inp.target_position, inp.target_velocity, inp.target_acceleration = TQ, TDQ, [0.0] * 7
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = VMAX, AMAX, JMAX
    inp.synchronization = Synchronization.Time
    inp.minimum_duration = 0.09
    with pytest.raises(RuckigError):
        otg.update(inp, out)


def test_stream_falls_back_to_unsynchronized_plan_and_reaches_target():
    stream = JerkLimitedStream(7, 0.002, VMAX, AMAX, JMAX)
    stream.reset(Q, DQ, DDQ)
    stream.retarget(TQ, TDQ, min_duration_s=0.09)
    prev = np.array(Q)
    for _ in range(200):
        sp = stream.step()
        assert np.all(np.isfinite(sp.q_rad))
        # Jerk-limited from a 1 rad/s velocity limit: no jump larger than one cycle at the limit.
        assert np.all(np.abs(sp.q_rad - prev) <= 1.0 * 0.002 + 1e-9)
        prev = sp.q_rad
    assert stream.sync_fallbacks == 1


def test_unsynchronized_plan_passes_every_joint_through_its_target():
    stream = JerkLimitedStream(7, 0.002, VMAX, AMAX, JMAX)
    stream.reset(Q, DQ, DDQ)
    stream.retarget(TQ, TDQ, min_duration_s=0.09)
    qs = np.array([stream.step().q_rad for _ in range(100)])
    # Each joint arrives at its target on its own time-optimal profile (then goes on at the target velocity).
    assert np.all(np.min(np.abs(qs - np.array(TQ)), axis=0) < 5e-4)


def test_next_target_plans_time_synchronized_again():
    stream = JerkLimitedStream(7, 0.002, VMAX, AMAX, JMAX)
    stream.reset(Q, DQ, DDQ)
    stream.retarget(TQ, TDQ, min_duration_s=0.09)
    stream.step()
    assert stream._inp.synchronization == Synchronization.No
    stream.retarget(np.array(TQ) + 0.01, None, min_duration_s=0.2)
    assert stream._inp.synchronization == Synchronization.Time
    for _ in range(150):
        stream.step()
    np.testing.assert_allclose(stream.setpoint().q_rad, np.array(TQ) + 0.01, atol=1e-6)


def test_target_velocity_at_the_limit_is_kept_just_inside_it():
    """Met in evaluation: J1 accelerating at -5.9 rad/s^2 toward a target velocity of exactly -1 rad/s (the limit,
    after clipping) has no ruckig profile in any synchronization; 0.99 of the limit has one."""
    q = [-0.5687069499032271, 0.5580707972717948, 0.04202665260403878, 2.354403555929913, 0.07889097292324326,
         0.09009350943758913, -0.2958301577105266]
    dq = [0.08644223673914292, -0.3380756256050448, -0.09873972408312474, -0.3589009330222847, 0.07231415319415224,
          0.6880236187053967, 0.3715071389922016]
    ddq = [-5.945359031082234, -10, 0, 0, 0, -5.10962575979003, 0]
    tq = [-0.6421296733354993, 0.4695913506035802, 0.02422441416361221, 2.299815930544348, 0.08705953825977711,
          0.1790578756537495, -0.2453531494542875]
    tdq = [-1.3, -0.5564719515095617, -0.2509831637909459, -0.5332450643308292, -0.03643091278615922,
           0.5808285467103806, 0.3134369972616701]
    otg, inp, out = Ruckig(7, 0.002), InputParameter(7), OutputParameter(7)
    inp.current_position, inp.current_velocity, inp.current_acceleration = q, dq, ddq
    inp.target_position, inp.target_velocity, inp.target_acceleration = tq, [-1.0] + tdq[1:], [0.0] * 7
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = VMAX, AMAX, JMAX
    inp.minimum_duration = 0.028
    for sync in (Synchronization.Time, Synchronization.No):
        inp.synchronization = sync
        with pytest.raises(RuckigError):
            otg.update(inp, out)
    stream = JerkLimitedStream(7, 0.002, VMAX, AMAX, JMAX)
    stream.reset(q, dq, ddq)
    stream.retarget(tq, tdq, min_duration_s=0.028)  # -1.3 is clipped to 0.99 of the limit
    assert stream._inp.target_velocity[0] == pytest.approx(-0.99)
    for _ in range(100):
        sp = stream.step()
        assert np.all(np.isfinite(sp.q_rad)) and np.all(np.abs(sp.dq_rad_s) <= 1.0 + 1e-9)
