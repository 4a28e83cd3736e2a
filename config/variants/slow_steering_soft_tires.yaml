# A simulated car that is not the one the controller is told about (issue 11): a slow steering
# servo (0.4 rad/s, 0.06 s lag, against the shipped 0.8 rad/s and 0.04 s) on tires 30 % softer
# than vehicle.* says. Only the plant changes (plant.*); the controller keeps the shipped tuning.
#   ptmpc excite --out runs/ex --params config/variants/slow_steering_soft_tires.yaml
#   ptmpc identify runs/ex --out runs/ex/identify
# then the same car with the identified overlay (identified_same_plant.yaml keeps the simulated
# car the same while the controller is told the identified vehicle.*):
#   ptmpc launch --scenario aggressive --controller switched --out runs/agg \
#     --params config/variants/slow_steering_soft_tires.yaml runs/ex/identify/identified_same_plant.yaml
/**:
  ros__parameters:
    plant:
      steering_rate_limit: 0.4
      steering_time_constant: 0.06
      front_stiffness_scale: 0.7
      rear_stiffness_scale: 0.7
