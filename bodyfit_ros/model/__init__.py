"""model layer of bodyfit_ros."""
