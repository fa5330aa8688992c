"""server: the planning server (zenoh and standard-library HTTP), its wire schema and a client.

Built on ``models`` and ``terrains``; ``console`` and any other program talk to it over the wire.

- ``messages``: the wire schema (the only one), ``codec``: its JSON by msgspec, ``images``: a reply's
  PNGs; ``client``: :class:`NoeClient` over zenoh;
- ``service``: the transport-agnostic :class:`~server.service.PlanningService`, composed of ``resolve``
  (requests against the terrain), ``expert_pool`` (the expert's processes), ``policy_runner`` (the
  policies and their renderers) and ``replies`` (the wire form of answers); ``flight``: simulated vehicles;
- ``zenoh_transport`` / ``http_transport``: the adapters; ``session``: settings and TOML;
  ``render_detail``: the level of detail the policy cameras are rendered with; ``cli``: ``noe serve``, ``noe schema``.
"""

from .client import NoeClient as NoeClient
from .client import ServerError as ServerError
from .messages import ErrorReply as ErrorReply
from .messages import FlightRequest as FlightRequest
from .messages import FlightStarted as FlightStarted
from .messages import GoalPoint as GoalPoint
from .messages import Health as Health
from .messages import MessageError as MessageError
from .messages import PlanImages as PlanImages
from .messages import PlanReply as PlanReply
from .messages import PlanRequest as PlanRequest
from .messages import StartPose as StartPose
from .messages import TerrainReply as TerrainReply
from .messages import VehiclePlan as VehiclePlan
from .messages import VehiclePose as VehiclePose
from .scaleout import ServerPool as ServerPool
from .session import ServerSettings as ServerSettings
from .session import ZenohSettings as ZenohSettings
