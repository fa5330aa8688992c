"""The expert (paper Section 2.3): OMPL RRT* over a Dubins airplane, kept between two elevation layers.

- ``planner`` — :class:`ExpertPlanner`, one request in, a :class:`models.path.PlannedPath` out;
- ``objective`` — the NOE cost ``alpha * length + beta * sum z`` as an OMPL objective;
- ``validity`` — the layer check the planner runs on its states;
- ``verification`` — the independent dense check any planner's path is judged by.

Nothing is imported here: the verification (which every server reply runs) must not pull in
OMPL, so a server whose OMPL is missing still serves its policies.
"""
