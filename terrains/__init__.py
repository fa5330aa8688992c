"""terrains: maps, layers, meshes, point clouds and camera rendering — noe's lowest layer.

Everything here is about the world the aircraft flies in — including who on the ground can see
it (observers, line of sight, viewsheds, exposure); nothing here knows about planners, policies or
transports.
"""

from .camera import CameraConfig as CameraConfig
from .camera import world_to_yaw_frame as world_to_yaw_frame
from .camera import yaw_frame_to_world as yaw_frame_to_world
from .collision import CollisionCost as CollisionCost
from .elevation_map import ElevationMap as ElevationMap
from .elevation_map import TerrainError as TerrainError
from .errors import NoeError as NoeError
from .errors import Refusal as Refusal
from .generation import DEFAULT_SEED as DEFAULT_SEED
from .generation import generate_terrain as generate_terrain
from .geo import GeoError as GeoError
from .geo import GeoReference as GeoReference
from .geo import map_xy as map_xy
from .io import default_terrain as default_terrain
from .io import import_dem as import_dem
from .io import load_terrain as load_terrain
from .io import rescale_terrain as rescale_terrain
from .io import save_terrain as save_terrain
from .io import terrain_id as terrain_id
from .layers import ClearanceMode as ClearanceMode
from .layers import ElevationLayers as ElevationLayers
from .layers import clearance_layer as clearance_layer
from .line_of_sight import line_of_sight as line_of_sight
from .line_of_sight import seen_by as seen_by
from .mesh import export_mesh as export_mesh
from .mesh import terrain_mesh as terrain_mesh
from .observers import MAX_OBSERVERS as MAX_OBSERVERS
from .observers import Observer as Observer
from .observers import check_observers as check_observers
from .observers import parse_observers as parse_observers
from .path_exposure import Exposure as Exposure
from .path_exposure import path_exposure as path_exposure
from .point_cloud import PointCloud as PointCloud
from .regions import Region as Region
from .regions import TerrainSplit as TerrainSplit
from .rendering import CameraImages as CameraImages
from .rendering import TerrainRenderer as TerrainRenderer
from .torch_lookup import elevation_torch as elevation_torch
from .viewshed import exposure_floor as exposure_floor
from .viewshed import minimum_visible_height as minimum_visible_height
from .viewshed import viewshed as viewshed
