"""terrains: maps, layers, meshes, point clouds and camera rendering — noe's lowest layer.

Everything here is about the world the aircraft flies in; nothing here knows about planners,
policies or transports.
"""

from .elevation_map import ElevationMap as ElevationMap
from .elevation_map import TerrainError as TerrainError
from .errors import NoeError as NoeError
from .layers import ClearanceMode as ClearanceMode
from .layers import ElevationLayers as ElevationLayers
from .layers import clearance_layer as clearance_layer
