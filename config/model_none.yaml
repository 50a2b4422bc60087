# The controller's model of the axis when none has been identified: no friction or inertia
# compensation, the valve section's (data-sheet) map. `pneumatic-cascade identify --out FILE`
# writes the identified one; the launch files take it as `model:=FILE`, `up` as `--model FILE`.
/**:
  ros__parameters:
    model:
      friction_compensation: none
      mass_feedforward: false
      valve_map: nominal
