# A lifted linear model z+ = A z + B u, x = C z, z = phi(x, u); published latched on `model`.

std_msgs/Header header
uint32 version              # increments with every accepted model
float64 dt                  # sampling step of the model (s)

string[] states             # n names
string[] inputs             # m names
string[] basis              # N expressions of states and inputs; the first n are the states

float64[] a                 # N x N, row-major
float64[] b                 # N x m, row-major
float64[] c                 # n x N, row-major ([I_n 0])

# fit statistics
uint64 snapshots
float64 condition_number
uint32 rank
float64 spectral_radius
float64[] residual_rms      # one-step residual RMS per lifted coordinate
