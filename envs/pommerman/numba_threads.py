"""numba's threading layer for the compiled Pommerman kernels: ``workqueue`` unless the user chose one.

numba prefers its OpenMP layer, whose worker threads spin-wait after every parallel loop; between two env steps
those spinning threads take the cores from torch's own work (on 2 cores a step at 4096 games went from ~6 ms to
~27 ms). The workqueue layer's workers sleep instead. Set NUMBA_THREADING_LAYER to choose another layer; the
choice is numba's, process-wide, and fixed once the first parallel kernel has run.
"""
import os

import numba

if "NUMBA_THREADING_LAYER" not in os.environ and numba.config.THREADING_LAYER == "default":
    numba.config.THREADING_LAYER = "workqueue"
