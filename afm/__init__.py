"""afm: 3-D UAV path planning with the artificial fluid method, on Warp kernels.

The device code lives in the top-level ``kernels/`` folder of the source tree and is
installed as ``afm.kernels``; in a source checkout it is mapped here on import.
"""

import importlib.util as _ilu
import os as _os
import sys as _sys

__version__ = "0.1.0"


def _map_source_kernels() -> None:
    here = _os.path.dirname(_os.path.abspath(__file__))
    if _os.path.isfile(_os.path.join(here, "kernels", "__init__.py")):
        return  # installed layout: afm/kernels is a real subpackage
    src = _os.path.join(here, _os.pardir, "kernels")
    init = _os.path.join(src, "__init__.py")
    if "afm.kernels" in _sys.modules or not _os.path.isfile(init):
        return
    spec = _ilu.spec_from_file_location("afm.kernels", init, submodule_search_locations=[src])
    module = _ilu.module_from_spec(spec)
    _sys.modules["afm.kernels"] = module
    spec.loader.exec_module(module)
    globals()["kernels"] = module


_map_source_kernels()

from .scene import Obstacle, Planner, Scene, SceneError, UAV, load_scene, scene_from_dict  # noqa: E402
from .field import Field, FieldResult, closest_points, velocity  # noqa: E402
from .mesh import MeshObstacle, load_mesh, mesh_closest_points  # noqa: E402
from .paths import Path, Status, TraceResult, plan, trace  # noqa: E402
from .families import box_seeds, grid_seeds, streamline_field, sweep  # noqa: E402

__all__ = [
    "Obstacle",
    "Planner",
    "Scene",
    "SceneError",
    "UAV",
    "load_scene",
    "scene_from_dict",
    "Field",
    "FieldResult",
    "closest_points",
    "velocity",
    "MeshObstacle",
    "load_mesh",
    "mesh_closest_points",
    "Path",
    "Status",
    "TraceResult",
    "plan",
    "trace",
    "sweep",
    "grid_seeds",
    "box_seeds",
    "streamline_field",
]
