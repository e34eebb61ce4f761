"""The ground server's REST and WebSocket API: ``build_app(gcs)`` (gcs/api/app.py), one router per tag.

=============== ===================================================================================
module          routes
=============== ===================================================================================
``server``      health, whoami, the wire's schemas, the 3D view's session cookie
``vehicles``    the vehicles and what they publish (read-only)
``control``     the control lease, the command verbs, the trajectory upload, the gcs heartbeat
``parameters``  the controller's and supervisor's parameters
``planning``    airframes, built-ins, planning (pure: nothing reaches a vehicle)
``simulation``  a simulated vehicle's wind and faults, switching airframe or FC link
``logs``        logs, replay data, the replay sessions and their WebSocket
``streams``     a vehicle's live stream (WebSocket)
=============== ===================================================================================

The routes' dependencies are in ``deps.py``, the one error shape in ``errors.py``, the response models in
``models.py``; the shared state (:class:`gcs.server.Gcs`) and the request bodies in gcs/server.py.
"""

from gcs.api.app import build_app

__all__ = ["build_app"]
