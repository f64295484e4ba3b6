"""Runs one PySPH example under PySPH's own interpreter (the peers venv), with the fixes that
../shared/PEERS.md lists, so that both codes solve the same problem:

    python pysph_driver.py dam_break_2d --dx 0.015 --tf 0.6 -d OUT [--scheme sisph]
    python pysph_driver.py taylor_green --nx 100 --re 100 --tf 0.5 -d OUT --scheme isph

- ``dam_break_2d`` takes particle mass and h from its module default dx = 0.03 m whatever ``--dx`` says:
  they are reset from the options here.
- ``taylor_green --scheme isph`` calls mpi4py's reduction through ``parallel_reduce_array`` in a serial
  run: bound to the serial one here.
Not imported by pisph: it needs PySPH, which lives in its own venv.
"""

import sys


def dam_break():
    import pysph.examples.dam_break_2d as db

    class DamBreak(db.DamBreak2D):
        def create_particles(self):
            db.h = self.h
            db.m = self.dx ** 2 * db.ro
            return super().create_particles()

    return DamBreak()


def taylor_green():
    import pysph.base.reduce_array as ra
    import pysph.sph.wc.shift as shift

    ra.parallel_reduce_array = ra.dummy_reduce_array
    shift.parallel_reduce_array = ra.dummy_reduce_array
    from pysph.examples.taylor_green import TaylorGreen

    return TaylorGreen()


if __name__ == "__main__":
    example = sys.argv.pop(1)
    app = {"dam_break_2d": dam_break, "taylor_green": taylor_green}[example]()
    app.run()
    if example == "taylor_green":
        app.post_process(app.info_filename)
