# A 4-trial grid over configs/quickstart.yaml: LSTM width x learning rate.
#   manipred sweep --config configs/quickstart.yaml --sweep configs/sweeps/quickstart_grid.yaml --workers 2
# Results: runs/sweeps/quickstart_grid/{leaderboard.md,leaderboard.csv,trials.json,trials/<id>/}.
# Run the same command again to resume (failed or interrupted trials run again). Format: see docs/SWEEPS.md.
name: quickstart-grid
description: LSTM hidden size x Adam learning rate on the quickstart data
method: grid
metric: {name: acc_video, goal: maximize}
parameters:
  model.init_args.encoder.hidden: [32, 64]
  model.init_args.optimizer.init_args.lr: [0.003, 0.001]
