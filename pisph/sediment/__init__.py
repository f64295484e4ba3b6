"""Sediment erosion by turbidity water particles (Wang et al. 2018 sec. 2.2; SPEC 9).

- ``threshold``: the horizontal-bed critical stress (input or a Shields fit) and Dey's (2003) slope
  correction;
- ``bed``: numba kernels on the interface bed particles: MLS normals, near-bed velocity, bed shear stress,
  and the relabelling of the bed's layers;
- ``erosion``: the step-level driver (IWP -> TWP), the only part the scheme calls;
- ``scour``: bed elevation, scour depths and eroded volume from the bed particles.
"""
