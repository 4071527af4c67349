"""mjx_cf: batched LIBERO-CF evaluation and Counterfactual Action Guidance on MuJoCo MJX."""
