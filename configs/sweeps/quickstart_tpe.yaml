# TPE (Optuna's model-based sampler) over configs/quickstart.yaml, with median pruning on train/loss.
#   manipred sweep --config configs/quickstart.yaml --sweep configs/sweeps/quickstart_tpe.yaml
# Several workers, here or on other machines, share the study through one storage:
#   manipred sweep --config configs/quickstart.yaml --sweep configs/sweeps/quickstart_tpe.yaml \
#     --storage sqlite:////shared/quickstart.db      # or postgresql://..., journal:/shared/quickstart.log
name: quickstart-tpe
method: tpe
n_trials: 16
seed: 0
metric: {name: acc_video, goal: maximize}
pruner: {name: median, monitor: train/loss, n_startup_trials: 4, n_warmup_steps: 5}
parameters:
  model.init_args.encoder.hidden: [32, 64, 128]
  model.init_args.encoder.proj: {distribution: int_uniform, min: 16, max: 96}
  model.init_args.optimizer.init_args.lr: {distribution: log_uniform, min: 1.0e-4, max: 1.0e-2}
  data.batch_size: {values: [5, 10]}
  trainer.max_epochs: 30
