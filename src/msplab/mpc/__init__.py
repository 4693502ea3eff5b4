"""Model-based control past the thesis: the EKF observer and the linear MPC.

:mod:`msplab.mpc.observer`
    EKF (filterpy) on the offset-augmented linear model, tuned from the encoder's
    quantisation noise.
:mod:`msplab.mpc.linear_mpc`
    Linear MPC with reference preview, stroke, input and rate constraints, a QP through
    ``casadi.qpsol``, a deadline and a fallback; registered as ``make_controller("mpc")``.
:mod:`msplab.mpc.qp_scaling`
    The MPC's QP rescaled (same minimiser) for a single-precision solver.
"""
