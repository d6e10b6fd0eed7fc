"""A show spread over machines (`vfs serve --cluster`): camera workers and a fitter as Ray
actors. Nothing here is imported unless a show asks for a cluster.

  payload.py  what a camera worker sends the fitter per frame (`CameraResult`)
  actors.py   `CameraWorker` (capture, foreground, tracking of one camera) and `Fitter`
  runner.py   Ray: joining a cluster, placing the actors, frame sets through them, faults
"""
