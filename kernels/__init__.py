"""OpenCL C sources of defocus_cl, one operation per ``.cl`` file.

Shipped inside the wheel as the package ``defocus_cl.kernels`` and read with
:mod:`importlib.resources` by :mod:`defocus_cl.backends.cl_runtime`.
"""
