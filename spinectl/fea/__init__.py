"""2D planar nonlinear magnetostatic model of one E-I actuator (`spinectl fea`).

Optional: needs NGSolve and Netgen (``pip install 'spinectl[fea]'``). Modules:
:mod:`.geometry` (the geometry file and its checks), :mod:`.mesh` (Netgen meshing per
angle), :mod:`.solve` (Newton solve, flux linkage, co-energy, virtual-work torque),
:mod:`.sweep` (the angle x current map as a CSV, one process per angle, resumable); the
command is :mod:`spinectl.cli.fea`.
"""
