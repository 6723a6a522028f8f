"""synth layer of bodyfit_ros."""
