"""Tolerances of the torch-twin tests, one constant per tolerance, each with its reason.

float64 twins must agree with bfref to ``F64`` (a mismatch there is a maths bug, not rounding);
the float32 constants bound rounding only. float32 has a unit roundoff of 2^-24 ~ 6e-8.
"""

#: float64 twin vs bfref: same formulas, reordered at most; errors are a few ulp of values <= 100
F64 = 1e-12

#: float32 element-wise formulas (rotation, canonicalization, bridge, interpolation) on inputs of
#: magnitude <= 10: each output is a handful of roundings of numbers <= ~20, ~20 * 6e-8 * 4 ulp
F32_ELEMENTWISE = 1e-5

#: float32 squared-distance costs summed over N * d <= 64 terms of magnitude <= ~100: relative
#: error ~ (N d) * 6e-8 ~ 4e-6
F32_COST_RTOL = 1e-5

#: float32 bilinear map read (grid_sample) of values <= ~3: the normalised coordinate is rounded
#: (|u| <= ~3, 1 ulp = 2.4e-7) and then scaled by W/2 = 32 cells, so weights move by ~1e-5;
#: times a cell-to-cell difference of <= ~0.1 (sdf over 3/64)
F32_MAP_READ = 1e-5

#: float32 field in a float64 plan vs the same plan with the float64 field: each Euler step adds
#: the field's float32 rounding (|v| <= ~1, tanh-MLP of 10-20 inputs: ~1e-6) times dt
F32_PLAN = 1e-5

#: torch plan vs bfref plan, both feeding the same float32 network: identical inputs, but the
#: torch side evaluates 2B tasks per call and bfref one task per branch; matmul blocking can
#: differ with the batch size (a few float32 ulp of |v| <= 1)
F32_TORCH_VS_BFREF = 1e-6

#: continuous SE(2) (translations up to 10) of a float64 plan: canonical inputs agree to ~1e-15,
#: world outputs carry |T| <= ~14 times the unit roundoff per transform step
F64_EQUIVARIANCE = 1e-9

#: continuous SE(2) of a plan with a float32 field: a canonical input that differs by ~1e-15 may
#: round to the neighbouring float32 (relative 6e-8) and the field's Lipschitz constant (~1-10)
#: and the Euler steps amplify it
F32_EQUIVARIANCE = 1e-5

#: float32 refinement vs bfref's float64 (tests/test_twin_refine.py): each step is a float32
#: gradient (distances of magnitude <= ~2, rounding ~1e-7) through M^{-1} (condition number
#: <= 1 + 16 smooth_weight / damping) clipped to max_step; over ~10 steps the waypoints drift by
#: ~1e-6 where the nearest obstacle is the same, measured 4e-6 at worst on the tiny fixture
F32_REFINE = 1e-4

#: float32 field vs the same network in float64 (tests/test_network.py, a random-init PlannerNet
#: of outputs |v| <= ~1.6): every layer rounds to float32 (2^-24 relative), ~10 layers deep with
#: sums of <= ~300 terms; measured 1.0e-6 .. 2.7e-6 at most over 4 seeds under OMP_NUM_THREADS=1,
#: 2 and the non-vectorised kernels (ATEN_CPU_CAPABILITY=default, MKL_ENABLE_INSTRUCTIONS=SSE4_2);
#: x10 for other CPUs. A wrong layer in one dtype moves it by ~1e-1
F32_FIELD_VS_F64 = 3e-5

# -- bf evaluate against b70044d's recorded rows (tests/test_compat.py) --------------------------
# The rows were recorded in float32 on one CPU. Measured with tools/float_drift.py (the
# compatibility command's 6 rows per method), worst relative move of a continuous metric (collision
# intensity, path length, diversity, their bootstrap intervals) away from the same planner run in
# float64, under each perturbation: OMP_NUM_THREADS=1 / 2, every weight moved by one ulp, the
# non-vectorised kernels (ATEN_CPU_CAPABILITY=default MKL_ENABLE_INSTRUCTIONS=SSE4_2). Two float32
# runs on two CPUs are at most twice that apart; the tolerance adds a factor of ~3 on top. Rates,
# counts and their intervals (discrete outcomes) moved under none of the perturbations and are
# compared exactly.

#: flow planners (2 and 5 Euler steps): worst 6.1e-5 (BridgeFlow, collision_intensity_ci, one
#: thread; one-ulp weights 3.0e-6 on diversity), FlowMP 2.7e-5 (collision_intensity_ci, one
#: thread); 2 x 6.1e-5 x ~4
EVAL_RTOL_FLOW = 5e-4

#: MPD (a guided DDIM sampler, 2-5 steps, whose guidance gradient amplifies the rounding): worst
#: 8.2e-4 (path_length, non-vectorised kernels), 3.5e-4 (diversity, one-ulp weights; another
#: AMD EPYC moved it by 3.0e-4, issue 24); 2 x 8.2e-4 x 3
EVAL_RTOL_DIFFUSION = 5e-3

#: exported planner (onnxruntime field, bfref steps) vs the torch planner it came from, the same
#: tasks and noise: identical float32 inputs to the field, but different kernels (onnxruntime's
#: MLAS convolutions and GEMMs against torch's oneDNN ones, other summation orders) round
#: differently, a few float32 ulp of |v| <= ~3 per call, doubled by omega = 2 and accumulated
#: over <= 5 Euler steps; measured 1.3e-6 on the shipped 2D planner (3 tasks, K = 8, 5 steps) and
#: at most 9.9e-6 over 8 tasks x K = 40 (benchmarks/bench_onnx.py); a bug (a wrong frame, branch or
#: time) moves plans by 1e-2 or more
F32_ONNX_VS_TORCH = 5e-5
