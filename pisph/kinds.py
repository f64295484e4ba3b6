"""Particle kinds. Stored as int8 in ``ParticleState.kind``."""

import numpy as np

FLUID = 0  # clear water (phase C)
TURBID = 1  # turbidity water particle, TWP (phase T)
WALL = 2  # wall layer: a PPE unknown, fixed in space
DUMMY = 3  # dummy layers behind a wall: pressure tied to a parent wall particle
BED = 4  # interface bed particle (IWP): a PPE unknown, erodible
BED_DUMMY = 5  # bed particle supporting the kernel under the interface
DORMANT = 6  # deep bed particle: outside every loop
INLET = 7  # inlet buffer particle
OUTLET = 8  # outlet buffer particle
BURIED = 9  # pile particle under an erodible bed: outside every loop until the scour uncovers it

NAMES = {FLUID: "fluid", TURBID: "turbid", WALL: "wall", DUMMY: "dummy", BED: "bed",
         BED_DUMMY: "bed_dummy", DORMANT: "dormant", INLET: "inlet", OUTLET: "outlet", BURIED: "buried"}

MOVING = (FLUID, TURBID)  # integrated by the momentum equation
SOLID = (WALL, BED)  # fixed unknowns of the PPE
DUMMIES = (DUMMY, BED_DUMMY)  # pressure tied to a parent
BUFFERS = (INLET, OUTLET)  # prescribed motion; PPE unknowns next to the fluid, Dirichlet further out
ASLEEP = (DORMANT, BURIED)  # in no neighbour list, no sum and no PPE row
SEDIMENT = (BED, BED_DUMMY, DORMANT)  # the erodible bed's layers, relabelled as it erodes


def mask(kind: np.ndarray, kinds) -> np.ndarray:
    """kind in kinds, elementwise: a lookup table indexed by the kind (np.isin sorted the array, and a
    step calls this about ten times)."""
    table = np.zeros(256, np.bool_)
    table[np.asarray(kinds, dtype=np.int64)] = True
    return table[np.asarray(kind).astype(np.uint8, copy=False)]


#: relative cost of a particle in a step, for the load balance: fluid rows run every pair loop, wall rows
#: the density and PPE ones, dummies are only neighbours, dormant bed particles are skipped entirely
LOAD = {FLUID: 1.0, TURBID: 1.0, WALL: 0.5, DUMMY: 0.05, BED: 0.5, BED_DUMMY: 0.05, DORMANT: 0.01, INLET: 1.0,
        OUTLET: 1.0, BURIED: 0.01}


def load_weight(state) -> np.ndarray:
    """Load-balance weight of each owned particle (``decomposition`` sees only these numbers)."""
    table = np.zeros(max(LOAD) + 1)
    for k, v in LOAD.items():
        table[k] = v
    return table[state.kind[: state.n_owned]]
