"""vision layer of bodyfit_ros."""
