"""fit layer of bodyfit_ros."""
