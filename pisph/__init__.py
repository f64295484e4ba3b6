"""pisph: incompressible SPH (ISPH, CISPH-HS-HL-ECS) with a turbidity-particle erosion model.

Wang, Shao, Li et al. (2018), "3D ISPH Erosion Model for Flow Passing a Vertical Cylinder",
J. Fluids Struct. 78:374-399.
"""

import os

# pisph's BLAS calls are PETSc's vector operations on a rank's unknowns: OpenBLAS's threads add nothing to
# them and spin between calls, on one core as much system time as a step of the 58k tank takes (150 ms)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
