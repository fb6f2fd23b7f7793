"""Training: one loop (:mod:`.loop`) over a task interface (:mod:`.task`), the tasks
(:mod:`.source_localization`, :mod:`.flocking`, :mod:`.own_data`), prediction and metrics
(:mod:`.predict`), re-evaluation (:mod:`.evaluate`) and the per-epoch log (:mod:`.history`).
The run directory's files are read and written by :mod:`airgnn_mesh.runs`."""
