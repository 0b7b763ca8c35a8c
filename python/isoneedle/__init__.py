"""isoneedle: real-time flexible needle insertion by FE simulation (docs/api.md, "Python API").

The package re-exports the compiled extension `isoneedle._isoneedle` (python/bindings.cpp): scenario
loading, the direct simulation, the control loop, and the study's trial and aggregation. Its
submodules are imported only when asked for: `isoneedle.study` runs studies on a Dask cluster
(`python3 -m isoneedle.study`, docs/studies.md), `isoneedle.plot` draws a study's figures and
`isoneedle.view` a run's 3D picture (matplotlib; docs/outputs.md), and `isoneedle.bridge` is the
client of `isoneedle serve` (`python3 -m isoneedle.bridge`, docs/bridge.md). The extension's types
are in its stubs, _isoneedle.pyi (PEP 561: py.typed).
"""
try:
    import numpy as _numpy  # noqa: F401  (the extension returns and takes numpy arrays)
except ImportError as _error:
    raise ImportError("isoneedle needs numpy (Debian: apt-get install python3-numpy): " + str(_error)) from None

from . import _isoneedle
from ._isoneedle import *  # noqa: F401,F403  (the extension's API is the package's)
from ._isoneedle import __doc__ as _extension_doc  # noqa: F401

__version__ = _isoneedle.__version__
__all__ = [name for name in dir(_isoneedle) if not name.startswith("_")]
