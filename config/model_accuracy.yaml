# Written by bench/forward.py (python -m bench.forward); read by physics/auto.py.
# Errors: worst over the benchmark designs in each regime, as a fraction of the largest |dx|.
reference: elastica Richardson extrapolation of n_elements 192 and 384
metric: max over designs of max_k |dx_k - ref_k| / max_k |ref_k|
cost_order:
- linear
- elastica
- fem2d
- fem3d
models:
  linear:
    time_per_design_s: 3.9040062496553674e-05
    errors:
      lambda_0-0.5: 0.0013921228795860112
      lambda_0-0.5_antiparallel: 0.0010021830324748891
      lambda_0.5-2: 0.001692097427102218
      lambda_0.5-2_antiparallel: 0.0013446497479712837
      lambda_2-8: 0.018926901307587896
      lambda_2-8_antiparallel: 0.034650404526012986
      lambda_8-30: 1.0914004879869776
      lambda_8-30_antiparallel: 0.9964163067621281
      lambda_30-inf: 8.320338195286574
      lambda_30-inf_antiparallel: 2.3630145413884875
  elastica:
    time_per_design_s: 9.570625000066002e-05
    errors:
      lambda_0-0.5: 0.0013917671707100675
      lambda_0-0.5_antiparallel: 0.0010082542777031316
      lambda_0.5-2: 0.001326087770247669
      lambda_0.5-2_antiparallel: 0.0010355376551509181
      lambda_2-8: 0.001376769461781125
      lambda_2-8_antiparallel: 0.001189798902422263
      lambda_8-30: 0.002374081812100621
      lambda_8-30_antiparallel: 0.006475071889469577
      lambda_30-inf: 0.006153415067369864
      lambda_30-inf_antiparallel: 0.008108386178300455
  fem2d:
    time_per_design_s: 1.1263352180000084
    errors:
      lambda_8-30: 0.21752114229885922
      lambda_8-30_antiparallel: 0.549216590403579
  fem3d:
    time_per_design_s: 7.341084289000037
    errors:
      lambda_8-30: 0.027400344982845916
