"""The paper's control core: pure math, no I/O.

Modules: ``model`` (Pinocchio nominal model), ``regressors`` (Y, Y_r, filtered W, y),
``pseudo_inertia`` (eqs. 3-5), ``natural`` (natural adaptation, eqs. 6, 15), ``ava`` (AVA and eAVA,
eqs. 8-12, 14, 16-19), ``tuning`` (eqs. 20-21), ``trajectory`` (q_d(t)), ``config`` and
``controller`` (eq. 13 and the four controllers CA, AVA, CA+AVA, CA+eAVA).
"""
