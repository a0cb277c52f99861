"""tubeherd: two unicycle robots joined by a flexible tube envelop an object and
drag it into a receptacle under model predictive control.

The method is that of "Non-Prehensile Object Transport by Nonholonomic Robots
Connected by Linear Deformable Elements"; equation numbers in docstrings are
the paper's.
"""

__version__ = "0.1.0"
