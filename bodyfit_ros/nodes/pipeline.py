"""pipeline: stereo_node, silhouette_node and tracker_node in one process.

Like a component container: the three nodes, unchanged, in one process and one
multi-threaded executor, with their own node names (so a params file's ``stereo_node:``,
``silhouette_node:`` and ``tracker_node:`` sections and ``/**`` apply as with separate
processes), the same parameters, topics and outputs. What they exchange -- ``points2``,
``disparity``, the silhouettes and the model masks -- is handed over as message objects
(:mod:`bodyfit_ros.ros.in_process`), never serialised, and still published over DDS
whenever another process subscribes. Example::

    pipeline --ros-args -r __ns:=/stereo --params-file config/bodyfit.yaml \
        -p init.clicks_file:=clicks.yaml

A ``-p name:=value`` reaches every node that declares ``name`` (``init.clicks_file``:
only the tracker; ``sync.queue_size``: stereo and tracker). rcl's ``-p node:name:=value``
matches a node's name only outside a namespace, so settings for one of the nodes go in a
params file's ``/**/tracker_node:`` (etc.) section.
"""

from __future__ import annotations

import sys

from bodyfit_ros.threads import use_one_blas_thread

use_one_blas_thread()   # before numpy is imported: the tracker's (see bodyfit_ros.threads)

from bodyfit_ros.nodes import silhouette_node, stereo_node, tracker_node  # noqa: E402

NODES = (stereo_node, silhouette_node, tracker_node)

#: Topics (as the nodes write them) the three nodes exchange inside the process.
IN_PROCESS_TOPICS = ('points2', 'disparity', 'left/silhouette', 'right/silhouette',
                     'left/model_mask', 'right/model_mask')


def main(argv=None) -> int:
    """Console entry point ``pipeline``."""
    from bodyfit_ros.ros.in_process import InProcessBus
    from bodyfit_ros.ros.node_main import run_nodes

    return run_nodes('pipeline', __doc__.split('\n\n')[0],
                     {module.NODE_NAME: module.PARAMS for module in NODES},
                     [module.make_node for module in NODES], argv,
                     context=lambda: InProcessBus(IN_PROCESS_TOPICS))


if __name__ == '__main__':
    sys.exit(main())
