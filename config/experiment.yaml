# Default configuration of the experiment (relacc-experiment BAG --config config/experiment.yaml,
# scripts/run_experiment.sh BAG [CONFIG]).  Every key is optional; missing keys take these values
# (relacc_analyzer.experiment.config.DEFAULTS).  An unknown key, in any section, is an error naming
# the nearest valid one.  See docs/experiment.md.

# Injected IMU grades (built-in navigation | tactical | mems, or grade-file paths) and error classes
# (paper eq. 18-19): every class of every grade is one chain player -> graft -> ekf -> analyzer.
grades: [tactical, mems]
classes: [abias, asf, awn, gbias, gsf, gwn, all]
# The clean chain (class none) is processed with this grade's filter model and smoothed: its
# smoothed solution is the reference of every error (the paper's "reference true values").
include_clean: true
reference_grade: navigation
# The GNSS floor of every grade (chain <grade>-floor): nothing grafted (seed null), filtered with
# that grade's model -- the error the GNSS and the filter leave with a perfect IMU.  It is a row of
# every table, a dashed line in every ADEV figure and the base of the error budget (budget.csv).
include_floor: true

# Seeds.  common: every class and grade uses `seed` (the `all` run then holds exactly the six
# single-class error realisations; both grades see the same normal sequences scaled by their own
# sigmas).  per_grade: grade k of `grades` uses seed + 1000 k.
seed: 1
seed_policy: common
# Monte Carlo: every class chain runs with `seeds` seeds, seed + k for k = 0..seeds-1 (k = 0 is the
# single-seed run; run directories of k > 0 are named <grade>-<class>-<mode>-s<k>); the clean and
# floor chains run once (they draw nothing).  ratios.csv, rmse.csv and budget.csv then carry the
# mean over the seeds and a 95 % Student-t interval of the mean; the paper check judges with it.
seeds: 1
# Gauss-Markov correlation time [s] of the injected biases and scale factors (0 = the grade file's
# value, 1 h for the built-in grades).  The filter models the same (ekf_node correlation_time).
correlation_time: 0.0

# Chains run at once (0 = number of CPU cores); each has its own ROS_DOMAIN_ID from this range
# (held with a lock file, so parallel chains and experiments never share one).
jobs: 0
domains: [120, 230]
results_dir: results
# Hang detectors (they only make a stuck run fail loudly; no result depends on them).
# run_timeout [s]: a chain must finish within it (0 = 600 s + 3 x the bag duration).
# finish_timeout [s]: a node must finish within it once the producers of its inputs have all
# exited 0 (0 = 120 s + 0.1 x the bag duration).  stop_grace: seconds given to interrupted nodes
# before SIGKILL.
run_timeout: 0.0
finish_timeout: 0.0
stop_grace: 3.0

# player_node: rate 0 = as fast as lossless; window start/end [s from the first message, end 0 =
# to the end]; topics empty = auto-detect (the only Imu / NavSatFix / map Odometry topic).
player:
  rate: 0.0
  start: 0.0
  end: 0.0
  imu_topic: ''
  gnss_topic: ''
  reference_topic: ''

# graft_node: nominal_rate [Hz] gives the first sample its dt (0 = it only starts the clock and
# is dropped, in every chain alike).
graft:
  nominal_rate: 0.0

# GNSS decisions: shared = every chain's EKF uses exactly the fixes the clean chain's EKF used
# (its chi-square gate decisions, ekf_node gnss_decisions_in/_out; the clean chain runs first), so
# that a ratio compares like with like; own = every chain gates its fixes itself.
gnss_decisions: shared

# ekf_node parameter overrides (see src/gnss_ins_ekf/config/ekf_node.yaml).  The experiment sets
# grade (the chain's filter grade), smooth, imu_rate (the bag's IMU rate), init (reference when the
# bag has a reference topic, else auto_level) and summary_file itself (grade, grade_file, smooth and
# summary_file here are refused; the values are checked as ekf_node checks them).  The lever arm IMU -> GNSS
# antenna comes from the bag's /tf_static (the IMU frame -> the NavSatFix frame; relacc-basebag
# writes it), as ekf_node takes it; set ekf: {lever_arm: [x, y, z]} (m, FRD) for a bag without one.
ekf: {}

# analyzer_node: reference clean = the clean chain runs first and every class and floor chain's
# MCAP file holds /errors/position|velocity|attitude against its smoothed solution (the paper's
# reference, what the report computes); the clean chain's own against the bag's reference when the
# bag has one (without include_clean: as auto).  auto = every chain against the bag's reference when it has one; bag = require it;
# none = record the solutions only.  The report's errors are always against the smoothed clean run.
# record: first_seed = no MCAP file for Monte Carlo replicates k > 0 (31 MB per 10-min run;
# their run directories are complete); all = every run; none = no MCAP file at all (the report
# computes every run's errors; batch mode, 60-min drive, back to back: 4 min 13 s against
# 11 min 50 s).  Other analyzer_node parameters may be given, except those the experiment sets
# per chain (output_dir, error_class, grade, seed, solution topics, ...).
analyzer:
  reference: clean
  record: first_seed
  compression: zstd
  adev_engine: numba

# relacc-report: the short-term band of eq. (20) [s], tau grid, ADEV engine, figures.
report:
  band: [0.005, 1.0]
  grid: octave
  engine: numba
  figures: true
