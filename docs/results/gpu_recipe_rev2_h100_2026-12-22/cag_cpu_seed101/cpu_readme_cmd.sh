cd /work/main
export PATH=/work/venv/bin:$PATH
CK=/work/s28/gpu/c9/ck/mjx_cf/checkpoints
time python -m mjx_cf.sweep --omega 0.5:3.0 --policy $CK/vla_l1 --prior $CK/va_l1 --seed 101 --out /work/s28/cpu_readme_cmd
