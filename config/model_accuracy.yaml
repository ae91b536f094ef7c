# Written by bench/forward.py (python -m bench.forward); read by physics/auto.py.
# Errors: worst over the benchmark designs in each regime, as a fraction of the largest |dx|,
# against fem3d where it converged to a stable shape (see 'references'), else the fine elastica;
# at a field with a shipped fem3d dataset (config/datasets/) also against its every design: the
# worse of the two is kept. fem3d's own entry is its discretisation error (reference level vs
# the next finer one); multifidelity's is its held-out and cross-validated error on its dataset.
# Size: 32 benchmark designs at 5 mT (fem3d L1 on 4 within 30 s), 7 fields, 176 designs of the shipped fem3d datasets; FEM budgets 10 s per level, 30 s for fem3d at the other fields (default; --full: 600 s fem3d, 150 s per level, 300 s at the other fields).
reference: fem3d mesh_level 1 where it converges to a stable shape, else elastica
  Richardson extrapolation of n_elements 192 and 384
references:
  lambda_0-0.5: 18 designs vs elastica Richardson extrapolation of n_elements 192
    and 384; 1 designs vs fem3d mesh_level 1
  lambda_0-0.5_antiparallel: 13 designs vs elastica Richardson extrapolation of n_elements
    192 and 384
  lambda_0.5-2: 18 designs vs elastica Richardson extrapolation of n_elements 192
    and 384; 1 designs vs fem3d mesh_level 1
  lambda_0.5-2_antiparallel: 13 designs vs elastica Richardson extrapolation of n_elements
    192 and 384
  lambda_2-8: 36 designs vs elastica Richardson extrapolation of n_elements 192 and
    384; 2 designs vs fem3d mesh_level 1
  lambda_2-8_antiparallel: 26 designs vs elastica Richardson extrapolation of n_elements
    192 and 384
  lambda_8-30: 33 designs vs elastica Richardson extrapolation of n_elements 192 and
    384; 71 designs vs fem3d dataset fem3d_e7d8ea0ce4d17d82_5000uT.npz; 5 designs
    vs fem3d mesh_level 1
  lambda_8-30_antiparallel: 26 designs vs elastica Richardson extrapolation of n_elements
    192 and 384; 105 designs vs fem3d dataset fem3d_e7d8ea0ce4d17d82_5000uT.npz
  lambda_30-inf: 18 designs vs elastica Richardson extrapolation of n_elements 192
    and 384; 1 designs vs fem3d mesh_level 1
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
    time_per_design_s: 4.554584376137427e-05
    errors:
      lambda_0-0.5: 0.005940201595404496
      lambda_0-0.5_antiparallel: 0.0010021830324748891
      lambda_0.5-2: 0.006385563639158905
      lambda_0.5-2_antiparallel: 0.0013446497479712837
      lambda_2-8: 0.018926901307587896
      lambda_2-8_antiparallel: 0.034650404526012986
      lambda_8-30: 1.0914004879869776
      lambda_8-30_antiparallel: 1.7685902202893826
      lambda_30-inf: 8.320338195286574
      lambda_30-inf_antiparallel: 2.3630145413884875
  elastica:
    time_per_design_s: 0.00013982256251665603
    errors:
      lambda_0-0.5: 0.005910499003821327
      lambda_0-0.5_antiparallel: 0.0010082542777031316
      lambda_0.5-2: 0.00591060234712721
      lambda_0.5-2_antiparallel: 0.0010355376551509181
      lambda_2-8: 0.005912937020895961
      lambda_2-8_antiparallel: 0.001189798902422263
      lambda_8-30: 0.054998905390494034
      lambda_8-30_antiparallel: 0.05796658483714763
      lambda_30-inf: 0.006153415067369864
      lambda_30-inf_antiparallel: 0.008108386178300455
  fem2d:
    time_per_design_s: 2.2497042734994466
    errors:
      lambda_8-30: 0.24598805067277124
      lambda_8-30_antiparallel: 0.7259784630025309
  multifidelity:
    time_per_design_s: 0.0002050931145826477
    errors:
      lambda_8-30_antiparallel: 0.0015895082805837562
      lambda_8-30: 0.0004907577940514471
    note: worst of 22 held-out fem3d designs of fem3d_e7d8ea0ce4d17d82_5000uT.npz
      (trained on 154) and 8-fold cross-validation over all 176 of them and 3 benchmark
      designs vs fem3d (that deflect)
  fem3d:
    time_per_design_s: 40.72307432100001
    errors:
      lambda_8-30: 0.0016244700876447379
    note: 'error of mesh_level 1 against mesh_level 2 on 1 designs (its own discretisation
      error) (carried over from the last run that measured it: python -m bench.forward
      --full)'
