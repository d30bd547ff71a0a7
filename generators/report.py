"""The one result of every generator's ``build``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from cocoa_db.jobs import JobReport


@dataclass
class BuildReport:
    """What one database build did.

    ``counts`` names what was built (the reachability: ``poses_total``, ``poses_ik``,
    ``poses_reachable``; the inverse reachability: ``members``, ``classes``; grasps: ``rays``,
    ``rays_cast``, ``tested``, ``valid``, ``force_closure``; IK: ``samples``). ``details`` holds
    what is particular to one database: the IK database's
    :class:`~cocoa_db.generators.ik.IKTestStats`, a grasp build's object and gripper names.
    """

    path: Path                          #: the committed store
    seconds: float                      #: wall time of this run, s
    counts: dict = field(default_factory=dict)   #: name -> int, what the store holds
    job: JobReport | None = None        #: the job engine's report (None: built in the driver alone)
    details: object = None              #: per-database statistics

    @property
    def executor(self) -> str:
        """The job engine's executor ("serial" when the build ran in the driver)."""
        return self.job.executor if self.job is not None else "serial"

    @property
    def workers(self) -> int:
        """Workers the job engine used (1 when the build ran in the driver)."""
        return self.job.workers if self.job is not None else 1

    def rate(self, count: str) -> float:
        """``counts[count]`` per second of this run."""
        return self.counts[count] / self.seconds if self.seconds > 0 else float("inf")


__all__ = ["BuildReport"]
