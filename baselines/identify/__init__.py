"""``robosync identify``: fit a 2-link arm's parameters to its logs and say how well it predicts.

    robosync identify run1.csv run2.csv --holdout run3.csv --out arm.json --plot fit.png

Reads the logs (``baselines.identify.logs``: time, joint positions, torques, velocities optional),
fits the lumped inertial, rotor and friction parameters (``baselines.identify.fit``: a regression,
then simulation error over short windows), prints the RMS position error at 50 / 100 / 200 ms
open-loop horizons on the held-out logs beside a constant-velocity predictor (and beside
``--compare``'s arm), plots predicted against measured positions, and writes a parameter file
(``baselines.identify.armfile``) whose arm a ``Scenario`` takes as its robots. See docs/identify.md.
"""

from baselines.identify.cli import add_parser, run

__all__ = ["add_parser", "run"]
