# Written by bench/forward.py (python -m bench.forward); read by physics/auto.py.
# Errors: worst over the benchmark designs in each regime, as a fraction of the largest |dx|,
# against fem3d where it converged to a stable shape (see 'references'), else the fine elastica.
# fem3d's own entry is its discretisation error (reference level vs the next finer one).
reference: fem3d mesh_level 1 where it converges to a stable shape, else elastica
  Richardson extrapolation of n_elements 192 and 384
references:
  lambda_0-0.5: 17 designs vs elastica Richardson extrapolation of n_elements 192
    and 384; 2 designs vs fem3d mesh_level 1
  lambda_0-0.5_antiparallel: 11 designs vs elastica Richardson extrapolation of n_elements
    192 and 384; 2 designs vs fem3d mesh_level 1
  lambda_0.5-2: 17 designs vs elastica Richardson extrapolation of n_elements 192
    and 384; 2 designs vs fem3d mesh_level 1
  lambda_0.5-2_antiparallel: 11 designs vs elastica Richardson extrapolation of n_elements
    192 and 384; 2 designs vs fem3d mesh_level 1
  lambda_2-8: 34 designs vs elastica Richardson extrapolation of n_elements 192 and
    384; 4 designs vs fem3d mesh_level 1
  lambda_2-8_antiparallel: 22 designs vs elastica Richardson extrapolation of n_elements
    192 and 384; 4 designs vs fem3d mesh_level 1
  lambda_8-30: 17 designs vs elastica Richardson extrapolation of n_elements 192 and
    384; 21 designs vs fem3d mesh_level 1
  lambda_8-30_antiparallel: 11 designs vs elastica Richardson extrapolation of n_elements
    192 and 384; 15 designs vs fem3d mesh_level 1
  lambda_30-inf: 17 designs vs elastica Richardson extrapolation of n_elements 192
    and 384; 2 designs vs fem3d mesh_level 1
  lambda_30-inf_antiparallel: 13 designs vs elastica Richardson extrapolation of n_elements
    192 and 384
metric: max over designs of max_k |dx_k - ref_k| / max_k |ref_k|
cost_order:
- linear
- elastica
- multifidelity
- fem2d
- fem3d
models:
  linear:
    time_per_design_s: 3.0642312509598923e-05
    errors:
      lambda_0-0.5: 0.021505436116443802
      lambda_0-0.5_antiparallel: 0.00831912474798634
      lambda_0.5-2: 0.02104836082260151
      lambda_0.5-2_antiparallel: 0.008016601697902023
      lambda_2-8: 0.02861645938867979
      lambda_2-8_antiparallel: 0.03141681922584807
      lambda_8-30: 1.0885741313628725
      lambda_8-30_antiparallel: 0.9882641111948295
      lambda_30-inf: 8.321647021475183
      lambda_30-inf_antiparallel: 2.3630145413884875
  elastica:
    time_per_design_s: 0.0001069920312488648
    errors:
      lambda_0-0.5: 0.02148001869215284
      lambda_0-0.5_antiparallel: 0.008319167855797976
      lambda_0.5-2: 0.02063217047613875
      lambda_0.5-2_antiparallel: 0.00801733653203818
      lambda_2-8: 0.019059855110662546
      lambda_2-8_antiparallel: 0.007424422503135627
      lambda_8-30: 0.023536767973296995
      lambda_8-30_antiparallel: 0.016034203145601444
      lambda_30-inf: 0.006153415067369864
      lambda_30-inf_antiparallel: 0.008108386178300455
  fem2d:
    time_per_design_s: 0.595519982499809
    errors:
      lambda_8-30: 0.2331391316300485
      lambda_8-30_antiparallel: 0.5743267075060584
  fem3d:
    time_per_design_s: 5.535007889499411
    errors:
      lambda_8-30: 0.002770509509206829
    note: error of mesh_level 1 against mesh_level 2 on 2 designs (its own discretisation
      error)
  multifidelity:
    time_per_design_s: 0.0007368841900006373
    errors:
      lambda_8-30_antiparallel: 0.006517834103046247
      lambda_8-30: 0.0030720034555286554
    note: worst of 16 held-out fem3d designs of fem3d_e7d8ea0ce4d17d82_5000uT.npz
      (trained on 112) and 8-fold cross-validation over all of them
