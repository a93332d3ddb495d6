# Any function np.ndarray -> np.ndarray on PYTHONPATH, e.g. perturbation.fn=my_sensors.remap
_target_: gsrl.perturbations.Custom
fn: ???
