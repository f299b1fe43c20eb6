# Random search over configs/quickstart.yaml, reproducible from the seed (trial n from (seed, n); raising n_trials keeps the
# earlier draws and only adds trials).
#   manipred sweep --config configs/quickstart.yaml --sweep configs/sweeps/quickstart_random.yaml --workers 2
# Spread over machines with W&B instead:
#   manipred sweep --to-wandb configs/sweeps/quickstart_random.yaml --config configs/quickstart.yaml --out wandb_sweep.yaml
#   wandb sweep wandb_sweep.yaml && wandb agent ENTITY/PROJECT/SWEEP_ID
name: quickstart-random
method: random
n_trials: 8
seed: 0
metric: {name: hm, goal: maximize}
parameters:
  model.init_args.encoder.hidden: [32, 64, 128]
  model.init_args.encoder.proj: {distribution: int_uniform, min: 16, max: 96}
  model.init_args.optimizer.init_args.lr: {distribution: log_uniform, min: 1.0e-4, max: 1.0e-2}
  data.batch_size: {values: [5, 10]}
  trainer.max_epochs: 30
