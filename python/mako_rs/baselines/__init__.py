"""Built-in baselines a control engineer would use (issue 18), registered by name in
``mako_rs.evaluation.BASELINES``: nonlinear MPC on the true plant (:mod:`.nmpc`,
``nmpc_oracle``, ``nmpc_nominal``, ``nmpc_oracle_h64``) and with Θ estimated online
(:mod:`.estimation`, ``nmpc_adaptive``), on the plants as CasADi expressions
(:mod:`.casadi_plants`), which need the ``baselines`` extra (casadi); and EDMD-with-control
adapted by recursive least squares (:mod:`.edmdc`, ``edmdc_rls``), which needs numpy and
mako_rs only; and the nominal linear design of any System, LQR and a box-constrained linear
MPC (:mod:`.linear`, ``lqr``, ``linear_mpc``), numpy only. :mod:`._problem` holds the MPC
problem the NMPC and EDMDc baselines share."""
