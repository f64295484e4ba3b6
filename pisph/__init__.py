"""pisph: incompressible SPH (ISPH, CISPH-HS-HL-ECS) with a turbidity-particle erosion model.

Wang, Shao, Li et al. (2018), "3D ISPH Erosion Model for Flow Passing a Vertical Cylinder",
J. Fluids Struct. 78:374-399.
"""

__version__ = "0.1.0"
