"""The planning service: terrain, expert and policies behind one ``plan`` call, with no transport.

zenoh and HTTP are thin adapters around :class:`PlanningService`; both call :meth:`plan_payload`
from their own threads and turn :class:`RequestError` into an error reply. The service composes
four parts, each with one job: :class:`~server.resolve.Resolver` checks a request against the
terrain, :class:`~server.expert_pool.ExpertPool` runs the expert in its processes,
:class:`~server.policy_runner.PolicyRunner` runs the policies' rollouts on their renderers, and
:class:`~server.replies.ReplyBuilder` turns an answer into its checked wire form. Each request names a
vehicle (:mod:`server.vehicles`): its limits and layers, and, for a policy, which of the server's
policy pairs flies it and the frame it flies in.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from models.config import PRESETS, ExpertConfig
from models.flight.scaled import scaled_result, scaled_step, unscaled
from models.mission import MEDIA_TYPES, export_mission, mission_vehicle
from models.path import Waypoint
from models.policy.onnx_cache import SHIPPED_CHECKPOINTS as SHIPPED_CHECKPOINTS
from models.vehicle import VehicleProfile, true_size_expert
from terrains import ElevationLayers, ElevationMap, terrain_id
from terrains.errors import NoeError
from terrains.render_pool import default_workers

from .clients import EXPERT_PER_CLIENT, ClientLimit, acting_for
from .errors import SHUTTING_DOWN as SHUTTING_DOWN
from .errors import RequestError as RequestError
from .expert_pool import ExpertPool, expert_unavailable
from .messages import (
    MAX_MISSION_BYTES,
    MAX_REQUEST_BYTES,
    PLANNERS,
    Health,
    MessageError,
    MissionRequest,
    Planner,
    PlanReply,
    PlanRequest,
    TerrainReply,
)
from .metrics import Metrics
from .policy_runner import PolicyRunner, load_folder, load_policies
from .render_detail import lod_pixels_for
from .replies import Progress, ReplyBuilder, progress_reporter
from .resolve import ResolvedPlan
from .scaleout import new_server_id
from .session import ServiceOptions
from .vehicles import MAX_SCALED_WORLDS, PolicyPair, ScaledPolicies, Vehicles, VehicleWorld, policy_choice


class PlanningService:
    """Holds one terrain, the expert pool and the loaded policy pairs; answers plan requests."""

    def __init__(self, emap: ElevationMap, *, policies: Mapping[str, str | Path] | None = None,
                 expert: ExpertConfig | None = None, options: ServiceOptions | None = None,
                 prefix: str = "noe", vehicles: Iterable[VehicleProfile] = (),
                 policy_folders: Sequence[str | Path] = ()) -> None:
        """``policies``: the primary pair, checkpoint (or ONNX file) per method, each one that does not
        load reported in :attr:`missing`; ``policy_folders``: further pairs (``noe serve --policies``),
        each loaded whole or a :class:`NoeError`; ``expert``: the expert's settings (default: those the
        primary pair's first policy was trained with, at true size where that was a vehicle's world
        scaled down, else the ``lite`` preset's), the world of the vehicle it names; ``prefix``: the
        zenoh key prefix, reported in health; ``vehicles``: profiles requests may name beyond the built-ins."""
        self.options = options or ServiceOptions()
        self.prefix = prefix
        self.emap = emap
        self.terrain_id = terrain_id(emap)
        self.server_id = new_server_id()
        """Names this server in health and plan replies and in its own keys (``server.scaleout``)."""
        self.metrics = Metrics()
        self.flights_active = 0
        """Set by the flight manager; reported in health."""
        self.closed = False
        """Set by :meth:`close`: every request from then on is a 503."""
        self.expert_limit = ClientLimit("expert requests in flight", EXPERT_PER_CLIENT)
        self.router_connected: Callable[[], bool | None] = lambda: None
        """Whether the zenoh transport's session reaches its router (it sets this), for health."""
        self._started = time.monotonic()
        backend = self.options.policy_backend
        further = [PolicyPair(load_folder(folder, backend)) for folder in policy_folders]
        loaded, self._missing = load_policies(policies or {}, backend)
        self.pairs = [PolicyPair(loaded), *further]
        """The policy pairs, the primary first: a request's policy is the first trained for its vehicle,
        else the first whose world scales to it (:func:`server.vehicles.policy_choice`)."""
        first = next(iter(loaded.values()), None)
        self.preset = first.config.preset if first is not None else None
        vehicles = tuple(vehicles)
        self.expert_config = expert or (true_size_expert(first.config.expert, vehicles) if first is not None
                                        else PRESETS["lite"].expert)
        self.layers = ElevationLayers.build(emap, self.expert_config.min_clearance_m,
                                            self.expert_config.max_clearance_m, self.expert_config.clearance_mode)
        self.vehicles = Vehicles(emap, self.expert_config, self.layers, vehicles)
        """The vehicles requests may name, each with its limits and layers (:mod:`server.vehicles`)."""
        self.expert = self._start_expert()
        """The expert's processes; ``None`` where the expert cannot run (see :attr:`missing`)."""
        try:
            self.runner = self._policy_runner(emap, loaded, self.expert_config, self.layers)
        except BaseException:
            if self.expert is not None:
                self.expert.close()
            raise
        self.scaled = ScaledPolicies(emap, self._scaled_runner, MAX_SCALED_WORLDS + len(further))
        """The runners of the other pairs and of scaled worlds, started as requests need them."""
        self.replies = ReplyBuilder(emap, self.terrain_id, self.expert_config, self.layers, self.server_id)

    def _policy_runner(self, emap: ElevationMap, policies: dict[str, Any], expert: ExpertConfig,
                       layers: ElevationLayers) -> PolicyRunner:
        options = self.options
        return PolicyRunner(
            emap, policies, expert, layers, lod_pixels=lod_pixels_for(emap, options.render),
            render_workers=default_workers() if options.render_workers is None else options.render_workers,
            render_threads=None if options.render_threads == "auto" else options.render_threads,
            policy_workers=options.policy_workers, plans_per_client=options.plans_per_client)

    def _scaled_runner(self, terrain: ElevationMap, pair: PolicyPair, world: str) -> PolicyRunner:
        """``pair``'s policies trained in ``world`` on ``terrain`` (this one divided by k), with that
        world's own limits and layers (their checkpoints' expert configuration)."""
        policies = {name: p for name, p in pair.policies.items() if pair.worlds[name].name == world}
        expert = next(iter(policies.values())).config.expert
        layers = ElevationLayers.build(terrain, expert.min_clearance_m, expert.max_clearance_m, expert.clearance_mode)
        return self._policy_runner(terrain, policies, expert, layers)

    def _start_expert(self) -> ExpertPool | None:
        why = expert_unavailable()
        if why is not None:
            self._missing["expert"] = why
            return None
        return ExpertPool(self.emap, self.expert_config, self.options.expert_workers)

    @property
    def missing(self) -> dict[str, str]:
        """Planners that were asked for and cannot answer, with why."""
        return dict(self._missing)

    @property
    def planners(self) -> list[Planner]:
        """Planners that can answer now."""
        loaded: list[Planner] = [] if self.expert is None else ["expert"]
        return loaded + [name for name in PLANNERS if any(name in pair.policies for pair in self.pairs)]

    def warm_up(self) -> None:
        """Run each policy once on every policy thread before the first request (:meth:`PolicyRunner.warm_up`)."""
        self.runner.warm_up()

    # -- queries ----------------------------------------------------------------------------

    def health(self) -> Health:
        return self.replies.health(planners=self.planners, missing=self.missing, prefix=self.prefix,
                                   flights_active=self.flights_active, uptime_s=time.monotonic() - self._started,
                                   preset=self.preset, router_connected=self.router_connected(),
                                   vehicles=self.vehicles.names)

    def terrain(self) -> TerrainReply:
        return self.replies.terrain()

    def plan_payload(self, payload: bytes | None, request_id: str | None = None,
                     on_progress: Progress | None = None, client: str | None = None) -> PlanReply:
        """Parse, validate and answer a JSON plan request from ``client`` (:mod:`server.clients`);
        a client's mistake is a :class:`RequestError`."""
        return self.plan(self.decode_plan(payload), request_id, on_progress, client)

    def decode_plan(self, payload: bytes | None) -> PlanRequest:
        """The plan request in ``payload``; one the schema refuses is a :class:`RequestError` (and counted)."""
        t0 = time.perf_counter()
        try:
            return PlanRequest.from_json(payload, max_bytes=MAX_REQUEST_BYTES)
        except MessageError as exc:
            self.metrics.record("invalid", False, time.perf_counter() - t0)
            raise RequestError.of(exc) from None

    def mission_payload(self, payload: bytes | None) -> tuple[bytes, str]:
        """A JSON mission request answered with the file's text and its media type (``models.mission``);
        a path that would leave the band, or a terrain without geo-reference, is a :class:`RequestError`."""
        try:
            request = MissionRequest.from_json(payload, max_bytes=MAX_MISSION_BYTES)
            path = request.path.to_dict()
            expert = self.vehicles.world(mission_vehicle(request.path.vehicle, request.vehicle)).expert
            text = export_mission(path, self.emap, request.format, request.altitude, expert)
        except MessageError as exc:
            raise RequestError.of(exc) from None
        except NoeError as exc:
            raise RequestError(str(exc)) from None
        return text.encode(), MEDIA_TYPES[request.format]

    def plan(self, request: PlanRequest, request_id: str | None = None,
             on_progress: Progress | None = None, client: str | None = None) -> PlanReply:
        """Answer one request, recording its latency; raises :class:`RequestError`.

        The reply's id is the request's own ``request_id`` if it chose one, else ``request_id``
        (the transport's), else a new one; ``on_progress`` gets a policy rollout's progress after
        each plan when the request chose its id. An expert request counts against ``client``'s
        :data:`~server.clients.EXPERT_PER_CLIENT` while it is in flight (``None``: no limit)."""
        t0 = time.perf_counter()
        ok = False
        try:
            job = self.resolve(request)
            reply_id = job.request_id or request_id or uuid.uuid4().hex[:12]
            if job.planner == "expert":
                with self.expert_limit.hold(client):
                    reply = self._expert_reply(job, reply_id)
            else:
                with acting_for(client):  # its plans wait in its own line of the policy threads
                    reply = self._policy_reply(job, reply_id, on_progress if job.request_id else None)
            ok = True
            return reply
        finally:
            self.metrics.record(request.planner, ok, time.perf_counter() - t0)

    def resolve(self, request: PlanRequest | Any) -> ResolvedPlan:
        """A plan or flight request checked, for its vehicle, and in world coordinates (:meth:`Resolver.resolve`)."""
        world = self.vehicles.world(getattr(request, "vehicle", self.expert_config.vehicle))
        return world.resolver.resolve(request, self.planners, self._missing)

    def _expert_reply(self, job: ResolvedPlan, request_id: str) -> PlanReply:
        assert self.expert is not None  # resolve() refuses the expert where it is missing
        x, y, z = map(float, job.start)
        start = Waypoint(x, y, z, yaw=job.start_yaw)
        goal = Waypoint(*map(float, job.goal))
        world = self.vehicles.world(job.vehicle)
        path = self.expert.plan(start, goal, timeout_s=job.timeout_s, seed=job.seed, observers=job.observers,
                                config=world.expert)
        return self.replies.plan_reply(request_id, path, observers=job.observers,
                                       check=path.extras.get("verification"), world=world)

    def _policy_reply(self, job: ResolvedPlan, request_id: str, on_progress: Progress | None) -> PlanReply:
        world = self.vehicles.world(job.vehicle)
        runner, k = self.policy_frame(job.planner, world)
        far_m = runner.policies[job.planner].config.camera.max_depth_m
        report = None if on_progress is None else progress_reporter(request_id, job, on_progress)
        if unscaled(k):
            return self.replies.rollout_reply(request_id, runner.answer(job, report), job, depth_max_m=far_m,
                                              world=world)
        step_report = None if report is None else lambda step: report(scaled_step(step, k))
        result = runner.answer(replace(job, start=job.start / k, goal=job.goal / k), step_report)
        return self.replies.rollout_reply(request_id, scaled_result(result, k), job, depth_max_m=far_m, world=world,
                                          policy_scale=k)

    def policy_frame(self, planner: str, world: VehicleWorld) -> tuple[PolicyRunner, float]:
        """The runner whose ``planner`` flies ``world``'s vehicle and k, the scale of its world
        (:func:`server.vehicles.policy_choice`); a vehicle no pair flies is a 400 saying why."""
        pair, k = policy_choice(planner, self.pairs, world.profile)
        if pair is self.pairs[0] and unscaled(k):
            return self.runner, k
        return self.scaled.runner(pair, planner, k), k

    def close(self) -> None:
        """Stop the pools: queued work is cancelled and running expert workers and renderer processes
        are terminated, so that shutdown does not wait out an expert's budget (requests in flight get
        a 503)."""
        self.closed = True
        if self.expert is not None:
            self.expert.close()
        self.scaled.close()
        self.runner.close()

    def __enter__(self) -> PlanningService:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
