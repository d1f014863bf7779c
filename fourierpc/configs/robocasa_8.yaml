# RoboCasa, the paper's 8-task ablation subset: the Pressing Buttons, Turning Levers and Twisting Knobs groups.
# extends: robocasa.yaml
#
# Everything else as robocasa.yaml (one multi-task policy, evaluated on the same 8 tasks).
# Train:  fourierpc fit --config robocasa_8.yaml
trainer:
  default_root_dir: runs/robocasa_8
data:
  init_args:
    tasks: [CoffeePressButton, TurnOnMicrowave, TurnOffMicrowave, TurnOnSinkFaucet, TurnOffSinkFaucet,
            TurnSinkSpout, TurnOnStove, TurnOffStove]
    cache_dir: data/robocasa/cache_8
