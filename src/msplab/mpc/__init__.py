"""Model-based control past the thesis: the EKF observers, the linear and the nonlinear MPC.

:mod:`msplab.mpc.observer`
    EKF (filterpy) on the offset-augmented linear model, tuned from the encoder's
    quantisation noise.
:mod:`msplab.mpc.linear_mpc`
    Linear MPC with reference preview, stroke, input and rate constraints, a QP through
    ``casadi.qpsol``, a deadline and a fallback; registered as ``make_controller("mpc")``.
:mod:`msplab.mpc.qp_scaling`
    The MPC's QP rescaled (same minimiser) for a single-precision solver.
:mod:`msplab.mpc.pressure_observer`
    EKF (filterpy) on the nonlinear actuator: position, velocity, chamber pressures and a
    valve offset; encoder, plus the chamber pressures where a log has them.
:mod:`msplab.mpc.nonlinear_mpc`
    Nonlinear MPC by real-time iteration (one condensed Gauss-Newton QP per sample through
    ``casadi.conic``) on that model, the linear MPC's protocol; ``make_controller("nmpc")``.
"""
