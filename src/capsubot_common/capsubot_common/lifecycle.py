"""A LifecycleNode whose change_state service refuses an invalid transition instead of dying.

Why this wrapper exists: rclpy's LifecycleNode (Jazzy, rclpy 7.1) serves
~/change_state by triggering the requested transition id on its state machine, which
raises RCLError ("Transition is not registered") for a transition that is not valid in the
current state, e.g. `ros2 service call /driver_node/change_state
lifecycle_msgs/srv/ChangeState "{transition: {id: 3}}"` while active. The exception leaves
the service callback and the executor's spin, and the node process dies: with a driver
that means its output stopped by a typo instead of by its own orderly shutdown. rclpy has
no public hook to validate a request first, and no public accessor of the current state.

So this class, and only it, uses what rclpy does expose: the node's services
(`Node.services`) with their public `srv_name` and `callback` attributes. It asks the
node's own ~/get_state and ~/get_available_transitions services (their callbacks, called
in-process) for the state and the transitions valid in it, answers an invalid request with
success false (and a log line naming the valid ones), and hands a valid one to rclpy's own
change_state callback. No private attribute of rclpy is read.
"""
from __future__ import annotations

from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
from rclpy.lifecycle import LifecycleNode


class GuardedLifecycleNode(LifecycleNode):
    """LifecycleNode with a change_state service that refuses invalid transitions (module
    docstring); `lifecycle_state()` and `valid_transitions()` read the state machine."""

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, **kwargs)
        prefix = self.get_fully_qualified_name() + '/'
        own = {service.srv_name[len(prefix):]: service for service in self.services
               if service.srv_name.startswith(prefix)}
        self._read_state = own['get_state'].callback
        self._read_transitions = own['get_available_transitions'].callback
        change_state = own['change_state']
        self._rclpy_change_state = change_state.callback
        change_state.callback = self._on_change_state

    def lifecycle_state(self) -> str:
        """The primary (or transition) state's label: 'unconfigured', 'active', ..."""
        return self._read_state(GetState.Request(), GetState.Response()).current_state.label

    def valid_transitions(self) -> dict[int, str]:
        """The transitions valid in the current state: id -> label."""
        response = self._read_transitions(GetAvailableTransitions.Request(),
                                                   GetAvailableTransitions.Response())
        return {item.transition.id: item.transition.label
                for item in response.available_transitions}

    def _on_change_state(self, request: ChangeState.Request,
                         response: ChangeState.Response) -> ChangeState.Response:
        valid = self.valid_transitions()
        label = request.transition.label.strip().lower()
        if label:
            chosen = next((tid for tid, name in valid.items() if name == label), None)
        else:
            chosen = request.transition.id if request.transition.id in valid else None
        if chosen is None:
            asked = label or f'id {request.transition.id}'
            self.get_logger().warning(
                f'transition {asked} refused in state {self.lifecycle_state()} (valid: '
                f'{", ".join(valid.values()) or "none, the node is finalized"})')
            response.success = False
            return response
        request.transition.id, request.transition.label = chosen, ''
        try:
            return self._rclpy_change_state(request, response)
        except Exception as error:  # rclpy's state machine refused it after all
            self.get_logger().error(f'transition {valid[chosen]} failed: {error}')
            response.success = False
            return response
