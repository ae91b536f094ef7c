# Inverse statics (babble dataset, forward surrogate, paper baseline, design solver). SI units.
# Read by tentacle_design_node.inverse.load_design_config(); every key has a default there.
babble:
  model: elastica            # forward model that generates the virtual motor babble
  step_deg: 15.0             # grid step of each magnetisation angle (24 values -> 24^3 designs)
  chunk_size: 576            # designs per chunk (one resumable file each)
  workers: 0                 # processes of the local pool; 0 means os.cpu_count()
  engine: auto               # local (process pool) | serial | auto (pool only when slow) | dask
  dask_address: ""           # engine = dask: a cluster's scheduler, e.g. tcp://10.0.0.5:8786 ("" starts a LocalCluster of `workers` processes; README: Running a babble on a cluster)

surrogate:
  hidden: [128, 128, 128]    # hidden widths of the forward MLP (SiLU)
  epochs: 2000               # full training (benchmark, and config/trained/): test MAPE 0.09 % (bench/results/inverse.json)
  batch_size: 1024
  learning_rate: 1.0e-2
  test_fraction: 0.15
  val_fraction: 0.15
  seed: 0
  threads: 1                 # torch.set_num_threads: on a loaded 2-core machine 2 threads trained 9x slower than 1

paper_baseline:
  theta_max_deg: 1.5         # angular resolution of the redundancy removal (1,768 of 13,824 kept at 5 mT)
  hidden_layers: 6
  hidden_width: 20
  max_epochs: 100
  max_fail: 6                # early stopping: validation error rose this many epochs in a row
  mu_initial: 1.0e-3
  mu_decrease: 0.1
  mu_increase: 10.0
  mu_max: 1.0e+10
  seed: 0

solver:
  field_range_tesla: [-0.010, 0.010]   # requests outside this range are refused
  coil_limit_tesla: 0.010              # the minimum-field search stops here
  field_levels_tesla: [0.002, 0.003, 0.004, 0.005, 0.006, 0.007, 0.008, 0.009, 0.010]
  n_starts: 6                # distinct grid basins refined on the surrogate
  basin_separation_deg: 30.0 # two starts closer than this (max over segments) are one basin
  surrogate_iterations: 30   # Levenberg-Marquardt iterations on the surrogate
  physics_iterations: 4      # Gauss-Newton/LM iterations on the physics model
  physics_candidates: 3      # surrogate optima taken on to the physics model
  fd_step_rad: 1.0e-3        # finite-difference step of the physics Jacobian
  feasible_abs_m: 5.0e-5     # reachable when max |error| <= max(abs, rel * max |request|)
  feasible_rel: 0.01
  absurd_factor: 5.0         # requests beyond this times the largest babble deflection are refused
  alternative_separation_deg: 10.0
  bifurcation_field_step: 0.02   # relative field step of the near-bifurcation probe
  bifurcation_gain: 5.0          # flag when |d dx / d log B| exceeds this times |dx|

multishape:                  # one magnetisation for several (shape, field) pairs (design/multishape.py)
  max_shapes: 8              # more pairs than this in one request are refused
  n_starts: 16               # distinct grid basins refined on the (stacked) surrogate
  surrogate_iterations: 12   # LM steps on the stacked surrogate (the physics LM finishes the job)
  physics_candidates_without_surrogate: 6   # grid starts taken to the physics where no surrogate exists
  physics_iterations_without_surrogate: 12  # LM steps on the physics from grid starts
  path_samples: 10           # samples of each straight field path B_j -> B_(j+1)
  path_jump_rad: 0.15        # a larger tangent change between samples is examined by halving the step
  path_refinements: 5        # ... this often; a jump that survives is a snap-through
  path_match_rad: 1.0e-3     # the path must end this close to the shape verified at B_(j+1)
