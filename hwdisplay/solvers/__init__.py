"""Solvers of Eq. 5 over the displays' operators, apart from the displays (each with a ``step()``).

- :class:`~hwdisplay.solvers.base.Solver`: the protocol (sample set, design, ``step``/``run``, objective);
- :class:`~hwdisplay.solvers.multiplicative.MultiplicativeUpdates`: Eq. 9 (the dual-layer display);
- :class:`~hwdisplay.solvers.sharing.SharingUpdates`: Eq. 13's multiplicative updates (pixel sharing);
- :class:`~hwdisplay.solvers.sart.SART`: Eq. 7 (the multilayer display);
- :class:`~hwdisplay.solvers.lbfgsb.LBFGSB`: Eq. 12 (the HDR display), and the joint solve of an animation.
"""
