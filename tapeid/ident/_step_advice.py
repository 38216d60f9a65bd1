"""The spring at the operating speed from logs without injection: how precisely it must be seen to be
called identifiable, and the experiment to run when it is not (issue 24, items 1 and 4).

Logs of ordinary operation observe the spring at the operating speed only through the loops'
response to the sensor noise and the start-ups' transients: on the lab's Fig. 4 plant two start-ups
and a steady run bound K_eff at 5 m/s to about 8 %, and the estimate lies 10 % off (1.2 of its
standard errors: the bound is honest, the number is no answer to 5 %). So the spring at the
operating speed is called identifiable only when its honest standard error is within `SPRING_AIM`
of its value: the 5 % the issue asks of every identifiable parameter, at two standard errors.
Otherwise the output names the experiment that identifies it: a log of set-point steps at the
operating speed (`tapeid excite --steps`, `tapeid.lab.design_steps`), which on the same plant
bounds it to 2-4 % a 4.5 s run with no injection (seeds 2, 5, 7: 602.8 +- 12, 608.5 +- 19, 599.8 +-
22 N/m, each sample counted once), so a log of two or more such runs is what to ask for.
"""

from __future__ import annotations

from tapeid.model import OperatingPoint

#: The spring at the operating speed is identifiable when its honest standard error is at most this
#: fraction of its value (a 5 % aim at two standard errors).
SPRING_AIM = 0.025


def step_experiment(op: OperatingPoint) -> str:
    """The experiment that identifies the spring at ``op``'s speed, as command lines to run."""
    speed, tension = f"{op.speed:g}", f"{op.tension:g}"
    return (f"to identify it, log a speed-step or tension-set-point-step run at {speed} m/s (ordinary operation "
            f"with small steps of the set-points): `tapeid excite --steps --design design/paper.toml --speed {speed} "
            f"--tension {tension} -o steps` (with your controller's design file) writes the schedule and "
            f"steps/dataset.toml lists the runs to log; on the virtual lab `tapeid lab run --design design/paper.toml "
            f"--experiment steps --excitation steps -o steps-log` logs them; add the runs to this dataset")
