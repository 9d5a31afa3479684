"""Verification helpers shared by the tests and the benchmarks, above both models and
beside the tools: the pure-Python twin of the co-simulation (`twin`) and the solve_ivp
reference of the plant's step (`reference`). Nothing in the product imports them."""
