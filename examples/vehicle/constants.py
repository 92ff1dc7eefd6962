"""Units and bounds of the vehicle case study, in one place (SI units; ``d > 0`` is left of the centreline).

The car's geometry, the control bounds, the lane threshold and the disk radius are those of the layer model in
:mod:`hocbf.models`, defined there once. Every module of the case study takes these from here: the model, the
simulator and metrics, the NMPC expert, the nominal and filtered controllers, the camera's cars, the policy and its
deployment.
"""

from hocbf import models

__all__ = [
    "DT", "L_R", "L_F", "CAR_LENGTH", "CAR_WIDTH", "LANE_HALF_WIDTH", "EDGE_HALF_WIDTH", "LANE_THRESHOLD",
    "LANE_BOUND", "TRUE_LANE_MARGIN", "CRASH_OVERLAP", "U_MIN", "U_MAX", "V_MAX", "DELTA_MAX", "JERK_MAX",
    "STEER_ACC_MAX", "SPEED_REF",
    "DISK_RADIUS", "DISK_SHIFT", "HARD_RADIUS", "EXPERT_RADIUS", "PARK_GAP", "RECORDED_PACKAGES",
    "SPEED_TARGETS",
]

# time
DT = 0.1                #: control period, integration step and NMPC stage (s), 10 Hz

# the car (paper eq. 12, as the reference code)
L_R = models.BICYCLE_L_R   #: rear axle to centre of mass (m), 2.78
L_F = models.BICYCLE_L_F   #: front axle to centre of mass (m), 2.78; l_r / (l_r + l_f) = 0.5
CAR_LENGTH = 5.0        #: length of the ego and obstacle boxes (m)
CAR_WIDTH = 2.0         #: their width (m)

# the road and the episode protocol
LANE_HALF_WIDTH = models.LANE_THRESHOLD   #: |d| >= 2 m ends an episode off the lane (paper protocol)
EDGE_HALF_WIDTH = 3.0   #: asphalt edge used for rendering (m)
LANE_THRESHOLD = LANE_HALF_WIDTH   #: the lane-keeping barriers keep |d| <= 2 m
LANE_BOUND = 1.97       #: the NMPC expert's hard |d| bound (m): the off-lane threshold minus 3 cm
#: Lane tightening (m) on true and noisy-true states (the calibrated margins on estimated states keep the true
#: state within it at the samples, :mod:`examples.vehicle.evaluation.lane_calibration`): the rows keep
#: ``|d| <= LANE_BOUND``. Exact lanes (``|d| <= 2``) do not imply the episode rule ``|d| < 2``: the boundary
#: itself counts as off the lane, and the held control moves the car between samples (a tuning policy that aimed
#: at 6 m/s directly touched ``|d| = 2`` in 1 of 50 episodes of the tuning seed with exact lanes).
TRUE_LANE_MARGIN = LANE_THRESHOLD - LANE_BOUND
CRASH_OVERLAP = 0.05    #: a crash is an ego/obstacle overlap above this fraction of the ego's area (paper protocol)

# controls and states
U_MIN = models.BICYCLE_U_MIN   #: layer-model control lower bounds (-7 m/s^2, -1 rad/s)
U_MAX = models.BICYCLE_U_MAX   #: upper bounds (7 m/s^2, 1 rad/s)
V_MAX = 15.0            #: speed bound (m/s), 0 <= v <= V_MAX
DELTA_MAX = 0.75        #: steering bound (rad)
JERK_MAX = 20.0         #: |jerk| bound of the expert model (m/s^3)
STEER_ACC_MAX = 10.0    #: |steering acceleration| bound of the expert model (rad/s^2)
SPEED_REF = 6.0         #: reference speed of the expert and the nominal controllers (m/s)
#: the vision policy's base speed: the measured one ("hold"), or one returning to SPEED_REF ("cruise")
SPEED_TARGETS = ("hold", "cruise")

# obstacle disks
DISK_RADIUS = models.OBSTACLE_RADIUS   #: radius r_D of the obstacle disk of the CBFs (m), 7.9
DISK_SHIFT = 5.0        #: disk centre pushed this far away from the lane centre (m)
HARD_RADIUS = 7.92      #: the NMPC expert's hard disk radius (m): the CBF's 7.9 m plus 2 cm
EXPERT_RADIUS = 8.0     #: the NMPC expert's soft disk radius (m)
PARK_GAP = 0.5          #: a parked (absent-obstacle) disk's edge lies this far outside the lane (m)

# provenance
RECORDED_PACKAGES = ("numpy", "casadi", "torch", "cv2")   #: versions recorded with every result (hocbf._provenance)
