"""The three scenarios of thesis Chapter 5, end to end: databases -> queries -> the simulated
controller.

- :func:`run_shelf` (Scenario 1, Algorithm 2; ``shelf.py``): the base fixed in front of a shelf;
  choose a grasp of the can on the 1.5 m board that is collision-free and has an IK solution (the
  next one when its reach cannot be planned), plan the reach, execute it, close the gripper, lift.
- :func:`run_mugs` (Scenario 2, Algorithm 3; ``mugs.py``): five mugs at random (seeded) on a
  table, the base fixed; a pre-check of which arm can take which mug to its goal; the left arm
  first, then the right arm; a mug that neither arm can take from its spot to its goal goes
  through an intermediate spot that one arm can place it on and the other can take it from.
- :func:`run_mobile` (Scenario 3; ``mobile.py``): set the table: the knife on the shelf, a base
  pose from the inverse reachability database, navigate, grasp, a second base pose for the
  knife's place on the dining table, navigate, place.

The package: ``run.py`` (:class:`~cocoa_db.query.scenarios.run.Run`: planner, simulation, step
log, snapshots, retries; :class:`ScenarioConfig`), ``steps.py`` (pick, place, tuck, fold,
navigate, drive, localize), ``world.py`` (the objects, grasped and released), ``carry.py``
(objects in the hand: sweeps, a configuration to drive with, the footprint), ``report.py``
(:class:`StepLog`, :class:`ScenarioReport`), ``snapshots.py`` (the PNGs), and one file per
scenario. Plans reach the controller through :mod:`cocoa_db.query.execute`.

Every plan comes from the query facade :class:`~cocoa_db.query.planner.Planner` and runs on the
simulated controller (:class:`~cocoa_db.query.execute.Simulation`): the next query starts from
the joint states the controller measured and the base pose its wheel odometry estimated (in the
mobile scenario corrected on arrival from an observation of the object it came for, or of the
spot it sets it down on: ``ScenarioConfig.localize_on_arrival``). Success is judged from the
simulation's true joint states by forward kinematics: an object held by a gripper rides with the
tool frame, ``T_world_object = T_world_tool(q) @ inv(T_object_tool)``, and must end within
``position_tolerance`` and ``rotation_tolerance`` of its goal.

Each run prints a step log (wall time of every query and execution), writes PNG snapshots of the
key steps (top-down and side views, like Figs. 5.1-5.3) and ``report.json``
(:class:`ScenarioReport`) when given an output folder. The databases must exist in ``db_dir``
(``cocoa-db scenario`` builds the missing small ones first: :data:`REQUIRED_DATABASES`).
"""

from __future__ import annotations

from cocoa_db.errors import InvalidInput
from cocoa_db.query.scenarios import mobile, mugs, shelf
from cocoa_db.query.scenarios.mobile import run_mobile
from cocoa_db.query.scenarios.mugs import place_mugs, run_mugs
from cocoa_db.query.scenarios.report import ScenarioReport, StepLog
from cocoa_db.query.scenarios.run import ScenarioConfig
from cocoa_db.query.scenarios.shelf import run_shelf

__all__ = ["ScenarioConfig", "ScenarioReport", "StepLog", "SCENARIOS", "REQUIRED_DATABASES", "run_scenario",
           "run_shelf", "run_mugs", "run_mobile", "place_mugs"]

#: scenario name -> its run function
SCENARIOS = {"shelf": run_shelf, "mugs": run_mugs, "mobile": run_mobile}

#: scenario -> the databases it reads: ("ik", arm), ("reachability", arm),
#: ("inverse_reachability", arm), ("grasp", object kind)
REQUIRED_DATABASES = {"shelf": shelf.DATABASES, "mugs": mugs.DATABASES, "mobile": mobile.DATABASES}


def run_scenario(name: str, db_dir, out_dir=None, config: ScenarioConfig = ScenarioConfig(), **kwargs) -> ScenarioReport:
    """Run scenario ``name`` (``"shelf"``, ``"mugs"`` or ``"mobile"``)."""
    if name not in SCENARIOS:
        raise InvalidInput(f"scenario must be one of {sorted(SCENARIOS)}, got {name!r}")
    return SCENARIOS[name](db_dir, out_dir, config, **kwargs)
