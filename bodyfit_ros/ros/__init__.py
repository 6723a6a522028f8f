"""ros layer of bodyfit_ros."""
