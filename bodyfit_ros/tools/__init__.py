"""tools layer of bodyfit_ros."""
