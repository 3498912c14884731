"""Scene events by name: changes of a scenario that test the anchoring of relative depth on static pixels.

A method that aligns each frame's relative depth to a reference on the pixels of the static scene
fails in known ways: the camera moves (every pixel changes, the calibration does not), an object is
moved (a patch of the "static" scene changes for good), someone walks through the view (a patch
changes for a while). Each event here is a function ``(scenario, frames) -> scenario`` placing one
of them in a run of ``frames`` frames, from the scenario keys of ``[camera.bump]`` and
``[[objects]] slide_*`` (docs/simulator.md, "Scene events"); :data:`EVENTS` names them for the
benchmark (``eval.benchmark.run_trajectory(..., events=...)``, ``kinedepth-viz benchmark --event``).

:func:`bump_camera`, :func:`slide_object` and :func:`add_person` are the building blocks, with any
values; every result passes ``scenario_parse.check_scene_events`` (one-line ``ScenarioError``).
The scenario's ``text`` stays the file it was read from: an event is not written into it, just as
``scenario.with_overrides`` does not write the frame count or seed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

from .scenario_parse import check_scene_events
from .scenario_spec import CameraBump, ObjectSlide, ObjectSpec, Scenario, ScenarioError, SlideProfile, Vec3

EventFn = Callable[[Scenario, int], Scenario]
"""An event: (scenario, frames of the run) -> the scenario with the event in it."""

PERSON_NAME = "person"
"""Object name (and segmentation label) of :func:`add_person`'s box."""
PERSON_SIZE: Vec3 = (0.5, 0.35, 1.7)
"""Person box [x, y, z], metres: shoulder width (along x, across the walk), body depth (along y, the
walking direction) and height. Round figures of an adult, not taken from an anthropometric table."""
PERSON_COLOR: Vec3 = (0.30, 0.32, 0.38)
"""Dark blue-grey, like a jacket and jeans; the box is untextured, as plain clothing nearly is."""
PERSON_PATH: tuple[Vec3, Vec3] = ((-0.56, 1.55, 0.10), (-0.56, -0.30, 0.10))
"""Start and end of the person's centre in the default room: standing on the floor (z = -0.75 + 0.85),
between the table's back edge (x = -0.3, 1 cm clear) and the back wall; from beyond the image's right
edge (the left wall 7.5 cm behind) to beside the cabinet (``shelf``, 2.5 cm clear), behind the robot."""


def _source(scenario: Scenario, what: str) -> str:
    return f"{scenario.source_path.name if scenario.source_path is not None else 'scenario'} ({what})"


def bump_camera(
    scenario: Scenario, *, frame: int, translation_m: Vec3 = (0.0, 0.0, 0.0), rotation_deg: Vec3 = (0.0, 0.0, 0.0)
) -> Scenario:
    """The scenario with the physical camera moved from ``frame`` on (``CameraBump``; calibration unchanged).

    Raises:
        ScenarioError: ``frame`` outside [0, frames), a non-finite motion.
    """
    bump = CameraBump(frame=frame, translation_m=tuple(translation_m), rotation_deg=tuple(rotation_deg))  # type: ignore[arg-type]
    out = dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera, bump=bump))
    check_scene_events(out, source=_source(scenario, "bump_camera"))
    return out


def slide_object(
    scenario: Scenario,
    name: str,
    *,
    to: Vec3,
    frames: tuple[int, int],
    yaw: float | None = None,
    profile: SlideProfile = "min_jerk",
) -> Scenario:
    """The scenario with object ``name`` sliding to ``to`` over ``frames`` = (start, end) (``ObjectSlide``).

    Raises:
        ScenarioError: no object ``name``, start/end not increasing, a non-finite target.
    """
    names = [o.name for o in scenario.objects]
    if name not in names:
        raise ScenarioError(f"{_source(scenario, 'slide_object')}: objects: no object named {name!r} (have {names})")
    slide = ObjectSlide(to=tuple(to), frames=tuple(frames), yaw=yaw, profile=profile)  # type: ignore[arg-type]
    objects = tuple(dataclasses.replace(o, slide=slide) if o.name == name else o for o in scenario.objects)
    out = dataclasses.replace(scenario, objects=objects)
    check_scene_events(out, source=_source(scenario, "slide_object"))
    return out


def add_person(
    scenario: Scenario, *, frames: tuple[int, int], path: tuple[Vec3, Vec3] = PERSON_PATH, name: str = PERSON_NAME
) -> Scenario:
    """The scenario with a person-sized box (:data:`PERSON_SIZE`) walking along ``path`` over ``frames``.

    The walk is at constant speed (``profile = "linear"``); before it the person stands at the start
    (out of view on the default path), after it at the end.

    Raises:
        ScenarioError: ``name`` taken by another object, or what :func:`slide_object` raises.
    """
    if name in (o.name for o in scenario.objects):
        raise ScenarioError(f"{_source(scenario, 'add_person')}: objects: an object is already named {name!r}")
    person = ObjectSpec(name=name, kind="box", size=PERSON_SIZE, position=path[0], color=PERSON_COLOR)
    out = dataclasses.replace(scenario, objects=(*scenario.objects, person))
    return slide_object(out, name, to=path[1], frames=frames, profile="linear")


# ----------------------------------------------------------------------------- the named events
def camera_bump(scenario: Scenario, frames: int) -> Scenario:
    """The camera is knocked at the middle frame: 1 cm to the right (camera x) and 0.5° of pan (about y).

    The values are a judgement, not a measurement: a hand or an elbow that brushes a tripod or a
    clamp-mounted camera without toppling it moves the head by millimetres to a centimetre and turns
    it by a fraction of a degree where a pan head or a clamp gives a little. At the default camera
    (fx 201.7 px at 320x240) that shifts the image by about 3 px (2.5-5.4 px over the table and the
    back wall): too little for a person to notice in the video, enough to move every static pixel off
    its reference.
    """
    return bump_camera(scenario, frame=frames // 2, translation_m=(0.01, 0.0, 0.0), rotation_deg=(0.0, 0.5, 0.0))


def object_moved(scenario: Scenario, frames: int) -> Scenario:
    """The green ``box`` on the table is pushed 20 cm to the left (+y) over 15 frames (1 s at 15 fps),
    smoothly (min-jerk), in the middle of the run; in short runs over a third of the frames."""
    duration = min(15, max(frames // 3, 1))
    start = (frames - duration) // 2
    box = next((o for o in scenario.objects if o.name == "box"), None)
    if box is None:
        raise ScenarioError(f"{_source(scenario, 'object_moved')}: objects: no object named 'box' to move")
    to = (box.position[0], box.position[1] + 0.20, box.position[2])
    return slide_object(scenario, "box", to=to, frames=(start, start + duration))


def person(scenario: Scenario, frames: int) -> Scenario:
    """A person walks in from the right edge of the image, behind the robot, to the cabinet during the
    middle third of the run and stays there (1.85 m: 0.9 m/s, a slow indoor walk, in a 90-frame run)."""
    third = max(frames // 3, 1)
    return add_person(scenario, frames=(third, max(2 * third, third + 1)))


def camera_bump_recalibrated(scenario: Scenario, frames: int) -> Scenario:
    """``camera_bump``, and the software is told the new pose (``CameraBump.recalibrated``): what remains
    is the depth model's changed view, which isolates the anchoring's recovery from a stale calibration."""
    bumped = camera_bump(scenario, frames)
    bump = dataclasses.replace(bumped.camera.bump, recalibrated=True)
    return dataclasses.replace(bumped, camera=dataclasses.replace(bumped.camera, bump=bump))


EVENTS: dict[str, EventFn] = {
    "camera_bump": camera_bump,
    "camera_bump_recalibrated": camera_bump_recalibrated,
    "object_moved": object_moved,
    "person": person,
}
"""Event name -> the function placing it in a run (``fn(scenario, frames)``)."""


def check_events(names: Sequence[str]) -> tuple[str, ...]:
    """The event names, de-duplicated in order.

    Raises:
        ValueError: ``unknown event 'x'; valid: camera_bump, object_moved, person``.
    """
    for name in names:
        if name not in EVENTS:
            raise ValueError(f"unknown event {name!r}; valid: {', '.join(EVENTS)}")
    return tuple(dict.fromkeys(names))


def apply_events(scenario: Scenario, names: Sequence[str]) -> Scenario:
    """The scenario with the named events (:data:`EVENTS`) placed in its ``frames``, in order.

    Raises:
        ValueError: an unknown name (:func:`check_events`); ScenarioError: an event that does not fit.
    """
    for name in check_events(names):
        scenario = EVENTS[name](scenario, scenario.frames)
    return scenario
