# Written by bench/forward.py (python -m bench.forward); read by physics/auto.py.
# Errors: worst over the benchmark designs in each regime, as a fraction of the largest |dx|,
# against fem3d where it converged to a stable shape (see 'references'), else the fine elastica;
# at a field with a shipped fem3d dataset (config/datasets/) also against its every design: the
# worse of the two is kept. fem3d's own entry is its discretisation error (reference level vs
# the next finer one); multifidelity's is its held-out and cross-validated error on its dataset.
# Size: 32 benchmark designs at 5 mT (fem3d L1 on 3 within 90 s), 7 fields, 128 designs of the shipped fem3d datasets; FEM budgets 20 s per level, 90 s for fem3d at the other fields.
reference: fem3d mesh_level 1 where it converges to a stable shape, else elastica
  Richardson extrapolation of n_elements 192 and 384
references:
  lambda_0-0.5: 17 designs vs elastica Richardson extrapolation of n_elements 192
    and 384; 2 designs vs fem3d mesh_level 1
  lambda_0-0.5_antiparallel: 12 designs vs elastica Richardson extrapolation of n_elements
    192 and 384; 1 designs vs fem3d mesh_level 1
  lambda_0.5-2: 19 designs vs elastica Richardson extrapolation of n_elements 192
    and 384
  lambda_0.5-2_antiparallel: 13 designs vs elastica Richardson extrapolation of n_elements
    192 and 384
  lambda_2-8: 38 designs vs elastica Richardson extrapolation of n_elements 192 and
    384
  lambda_2-8_antiparallel: 26 designs vs elastica Richardson extrapolation of n_elements
    192 and 384
  lambda_8-30: 35 designs vs elastica Richardson extrapolation of n_elements 192 and
    384; 71 designs vs fem3d dataset fem3d_e7d8ea0ce4d17d82_5000uT.npz; 3 designs
    vs fem3d mesh_level 1
  lambda_8-30_antiparallel: 26 designs vs elastica Richardson extrapolation of n_elements
    192 and 384; 57 designs vs fem3d dataset fem3d_e7d8ea0ce4d17d82_5000uT.npz
  lambda_30-inf: 19 designs vs elastica Richardson extrapolation of n_elements 192
    and 384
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
    time_per_design_s: 0.0002415945312606027
    errors:
      lambda_0-0.5: 0.021505436117043693
      lambda_0-0.5_antiparallel: 0.00831912474901051
      lambda_0.5-2: 0.001692097427102218
      lambda_0.5-2_antiparallel: 0.0013446497479712837
      lambda_2-8: 0.018926901307587896
      lambda_2-8_antiparallel: 0.034650404526012986
      lambda_8-30: 1.0914004879869776
      lambda_8-30_antiparallel: 0.9964163067621281
      lambda_30-inf: 8.320338195286574
      lambda_30-inf_antiparallel: 2.3630145413884875
  elastica:
    time_per_design_s: 0.0013263460624983736
    errors:
      lambda_0-0.5: 0.021480018692752713
      lambda_0-0.5_antiparallel: 0.008319167856822147
      lambda_0.5-2: 0.001326087770247669
      lambda_0.5-2_antiparallel: 0.0010355376551509181
      lambda_2-8: 0.001376769461781125
      lambda_2-8_antiparallel: 0.001189798902422263
      lambda_8-30: 0.054998905390494034
      lambda_8-30_antiparallel: 0.04284925601776958
      lambda_30-inf: 0.006153415067369864
      lambda_30-inf_antiparallel: 0.008108386178300455
  fem2d:
    time_per_design_s: 25.03865574299971
    errors:
      lambda_8-30: 0.13140426197357807
      lambda_8-30_antiparallel: 0.14209726243342566
  fem3d:
    time_per_design_s: 40.72307432100001
    errors:
      lambda_8-30: 0.0016244700876447379
    note: error of mesh_level 1 against mesh_level 2 on 1 designs (its own discretisation
      error)
  multifidelity:
    time_per_design_s: 0.002358992459999172
    errors:
      lambda_8-30_antiparallel: 0.006517834103046247
      lambda_8-30: 0.0030720034555286554
    note: worst of 16 held-out fem3d designs of fem3d_e7d8ea0ce4d17d82_5000uT.npz
      (trained on 112) and 8-fold cross-validation over all of them
