"""tubeherd: two unicycle robots joined by a flexible tube envelop an object and
drag it into a receptacle under model predictive control.

The method is that of "Non-Prehensile Object Transport by Nonholonomic Robots
Connected by Linear Deformable Elements"; equation numbers in docstrings are
the paper's.
"""

import os

# The MPC's linear algebra is on small matrices (120 x 120), where a threaded BLAS
# only adds synchronisation: 10x slower solves were measured with two processes
# on two cores. Takes effect when tubeherd is imported before numpy; an explicit
# setting of the variable wins.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

__version__ = "0.1.0"
