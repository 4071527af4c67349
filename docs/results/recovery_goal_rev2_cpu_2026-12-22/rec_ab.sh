set -x
cd /work/main
export PATH=/work/venv/bin:$PATH
time python -m mjx_cf.data recovery --policy /work/s27/run_r2 --base /work/s27/goal_ft_r2 --out /work/s28/goal_rec \
  --takeover 0.1:0.6 --set layout_suites=libero_goal lin_demos=20 cf_suites= 
time python -m mjx_cf.train --data /work/s28/goal_rec --out /work/s28/run_rec --set train.steps=3000 train.eval_interval=0 train.save_interval=3000 --no-progress
time python -m mjx_cf.sweep --policy /work/s28/run_rec --suite libero_goal --trials 5 --guidance none --seed 101 --out /work/s28/eval_rec
