# Status of a knr controller, published on `status` each tick (or at a decimated rate).

std_msgs/Header header

# phase of the controller
uint8 PHASE_EXPLORE=0
uint8 PHASE_TRACK=1
uint8 PHASE_SAFE=2          # stale or missing state: the safe command is published
uint8 phase

# outcome of the last Newton-Raphson step (knr::newton::StepStatus)
uint8 STEP_CONVERGED=0
uint8 STEP_SATURATED=1
uint8 STEP_SINGULAR_JACOBIAN=2
uint8 STEP_NON_FINITE=3
uint8 step_status

float64 t_track             # s since the track phase began (the reference clock)
float64[] state             # the state the tick used, n values
float64[] output            # y = h(x) of that state, k values
float64[] setpoint          # r(t), k values (what the output should be now)
float64[] reference         # r(t + T), k values
float64[] prediction        # g(x, u), k values
float64[] command           # the published command, m values
float64 state_age_s         # age of the state sample when the tick used it

uint64 ticks
uint64 missed_ticks
uint64 rejected_messages    # malformed / non-finite / wrong-length inputs dropped
uint64 state_timeouts

uint32 model_version        # 0: no model yet
float64 model_condition_number
float64 model_spectral_radius
float64 tick_compute_us

# change detection of the online learner (knr::online::monitor)
uint32 changes_detected     # plant changes detected since start
float64 change_statistic    # the monitor's CUSUM statistic (a change is flagged at its threshold)

string message              # human-readable reason for the phase / status
