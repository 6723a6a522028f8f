"""nodes layer of bodyfit_ros."""
