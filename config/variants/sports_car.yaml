# A second car, to run the same controller on a vehicle it was not developed on:
#   ptmpc experiment table3 --out DIR --params config/variants/sports_car.yaml
# A 1400 kg rear-drive sports coupe on stiff, grippy tires. Stiffness is given per axle here
# (cornering_stiffness_convention: per_axle), as most data sheets do.
/**:
  ros__parameters:
    vehicle:
      mass: 1400.0
      yaw_inertia: 2000.0
      cg_to_front_axle: 1.20
      cg_to_rear_axle: 1.30
      front_cornering_stiffness: 180000.0
      rear_cornering_stiffness: 200000.0
      friction_coefficient: 1.1
      cornering_stiffness_convention: per_axle
      cg_height: 0.45
      drive_front_share: 0.0
      max_drive_power: 250000.0
      brake_front_share: 0.68
