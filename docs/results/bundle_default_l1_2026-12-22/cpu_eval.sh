cd $REPO
export PATH=/work/venv/bin:$PATH
lscpu | grep "Model name"
time python -m mjx_cf.sweep --omega 0.5:3.0 --out runs/readme_cmd
time python -m mjx_cf.sweep --suite cf_spatial libero_spatial --trials 3 --omega 1.5,2,3 --guidance none tf va --seed 7 --out runs/seed7_cag
