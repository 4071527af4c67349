cd /work/main
export PATH=/work/venv/bin:$PATH
CK=/work/s28/gpu/c9/ck/mjx_cf/checkpoints
time python -m mjx_cf.sweep --suite cf_spatial --trials 3 --omega 2,3 --guidance none tf va --policy $CK/vla_l1 --prior $CK/va_l1 --seed 101 --out /work/s28/cpu_cag
