# The paper's controller exactly: no input-delay compensation (mpc.input_delay: 0).
#   ptmpc experiment table3 --out DIR --params config/variants/paper_exact_controller.yaml
/**:
  ros__parameters:
    mpc:
      input_delay: 0.0
