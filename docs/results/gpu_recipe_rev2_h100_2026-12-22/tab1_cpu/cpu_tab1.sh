cd /work/main
export PATH=/work/venv/bin:$PATH
CK=/work/s28/gpu/c9/ck/mjx_cf/checkpoints
time python -m mjx_cf.sweep --policy $CK/vla_l1 --suite libero_spatial libero_object libero_goal libero_10 --trials 3 --guidance none vision_only language_only --seed 7 --out /work/s28/cpu_tab1
