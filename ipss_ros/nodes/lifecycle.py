# Copyright 2026 The ipss_ros Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
One node logic, two node forms: a plain ``rclpy`` node and a managed (lifecycle) node.

A node's logic is a :class:`NodeLogic` subclass: it declares its parameter table
(:meth:`NodeLogic._declare`), validates the values and builds its state and publishers
(:meth:`NodeLogic._configure`, through :meth:`NodeLogic._publisher`), creates its
subscriptions and timers (:meth:`NodeLogic._start`, through :meth:`NodeLogic._subscription` /
:meth:`NodeLogic._timer`), and processes input only while :attr:`NodeLogic.active`. It is
combined with

* ``rclpy.node.Node`` for the plain node (``ros2 run ipss_ros ipss_driver``):
  :meth:`NodeLogic._bring_up` runs declare → configure → start in the constructor, so a bad
  configuration stops the node at start-up (exit 2, see :func:`ipss_ros.nodes.common.run`);
* :class:`ManagedNode` for the managed node (``ros2 run ipss_ros ipss_driver_managed``), driven
  through the ``lifecycle_msgs`` services ``<node>/change_state`` / ``<node>/get_state``:

  ============ ==========================================================================
  transition   what it does
  ============ ==========================================================================
  configure    validates the parameters and builds the configuration, the state, the
               publishers, subscriptions and timers; a bad value fails the transition
               (the node stays *unconfigured*, an error line names the key)
  activate     input is processed and results are published (lifecycle publishers on)
  deactivate   input is ignored (not counted) and nothing is published
  cleanup      releases publishers, subscriptions, timers and the state (back to *unconfigured*)
  shutdown     the same from any state (*finalized*; the process stays up until SIGINT/SIGTERM)
  ============ ==========================================================================

  The parameters are declared in the constructor, so a params file and ``-p`` set them before
  ``configure``, and ``ros2 param`` sees them in every state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ipss_ros.core.errors import ConfigError
from lifecycle_msgs.srv import ChangeState
from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node


class NodeLogic:
    """
    A node's logic, independent of its form (see the module docstring).

    Subclasses implement :meth:`_declare`, :meth:`_configure` and :meth:`_start`; their
    callbacks return at once unless :attr:`active`. Used only mixed into a ``Node``.
    """

    #: Input is processed and results published only while True.
    active: bool = False

    # --- to implement ----------------------------------------------------------------------

    def _declare(self) -> None:
        """Declare the parameter table (no validation)."""
        raise NotImplementedError

    def _configure(self) -> None:
        """
        Validate the parameters, build the configuration, the state and the publishers.

        :raises ConfigError: naming the offending key.
        """
        raise NotImplementedError

    def _start(self) -> None:
        """Create the subscriptions and timers."""
        raise NotImplementedError

    # --- entities --------------------------------------------------------------------------

    def _publisher(self, *args: Any, **kwargs: Any) -> Any:
        """
        ``create_publisher``.

        (a lifecycle publisher in a managed node), released by :meth:`_release`.
        """
        node: Any = self
        pub = node.create_publisher(*args, **kwargs)
        self._entities().append(('publisher', pub))
        return pub

    def _subscription(self, *args: Any, **kwargs: Any) -> Any:
        """``create_subscription``, released by :meth:`_release`."""
        node: Any = self
        sub = node.create_subscription(*args, **kwargs)
        self._entities().append(('subscription', sub))
        return sub

    def _timer(self, period_s: float, callback: Callable[[], None], **kwargs: Any) -> Any:
        """``create_timer``, released by :meth:`_release`."""
        node: Any = self
        timer = node.create_timer(period_s, callback, **kwargs)
        self._entities().append(('timer', timer))
        return timer

    def _entities(self) -> list[tuple[str, Any]]:
        """Return the entities made through this class so far (created on first use, per node)."""
        entities: list[tuple[str, Any]] | None = getattr(self, '_logic_entities', None)
        if entities is None:
            entities = []
            self._logic_entities = entities
        return entities

    def _release(self) -> None:
        """Stop processing; destroy every publisher, subscription and timer made by this class."""
        self.active = False
        node: Any = self
        entities = self._entities()
        while entities:
            kind, entity = entities.pop()
            if kind == 'timer':
                node.destroy_timer(entity)
            elif kind == 'subscription':
                node.destroy_subscription(entity)
            else:
                node.destroy_publisher(entity)

    def _bring_up(self) -> None:
        """Return the plain node's start: declare, configure, start, active."""
        self._declare()
        self._configure()
        self._start()
        self.active = True


class ManagedNode(LifecycleNode):
    """
    The lifecycle form of a :class:`NodeLogic`.

    (mix the logic in front: ``class X(Logic, ManagedNode)``).
    """

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        # rclpy (7.1.6) raises from the change_state service on a transition the current state does
        # not have, which ends the node's spin; answer such a request with success = False instead
        change_state = self._service_change_state
        handle = change_state.callback

        def guarded(
            request: ChangeState.Request, response: ChangeState.Response
        ) -> ChangeState.Response:
            available = {t[0] for t in self._state_machine.available_transitions}
            if not request.transition.label and request.transition.id not in available:
                self.get_logger().warning(
                    f'transition {request.transition.id} refused: the state '
                    f'{self._state_machine.current_state[1]!r} has only {sorted(available)}'
                )
                response.success = False
                return response
            return handle(request, response)  # type: ignore[no-any-return]

        change_state.callback = guarded
        logic: Any = self
        logic._declare()

    def create_publisher(self, *args: Any, **kwargs: Any) -> Any:  # type: ignore[override]
        """
        Publish of the logic are lifecycle publishers (enabled only while active).

        rclpy's own publishers (parameter events, ``/rosout``) are made in ``Node.__init__``,
        before this node's lifecycle state machine exists: those stay plain publishers.
        """
        if '_managed_entities' not in self.__dict__:
            return Node.create_publisher(self, *args, **kwargs)
        return self.create_lifecycle_publisher(*args, **kwargs)

    def destroy_publisher(self, publisher: Any) -> bool:
        self._managed_entities.discard(publisher)
        return Node.destroy_publisher(self, publisher)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        logic: Any = self
        try:
            logic._configure()
            logic._start()
        except ConfigError as err:
            logic._release()
            self.get_logger().error(
                f'configure failed: invalid configuration: parameter {err.key!r}: {err.why}'
            )
            return TransitionCallbackReturn.FAILURE
        except ParameterException as err:
            logic._release()
            self.get_logger().error(f'configure failed: invalid configuration: {err}')
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info('configured')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        ret = super().on_activate(state)  # enables the lifecycle publishers
        if ret == TransitionCallbackReturn.SUCCESS:
            logic: Any = self
            logic.active = True
            self.get_logger().info('active')
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        logic: Any = self
        logic.active = False
        self.get_logger().info('inactive')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        logic: Any = self
        logic._release()
        self.get_logger().info('cleaned up')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        logic: Any = self
        logic._release()
        self.get_logger().info('shut down (finalized)')
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        logic: Any = self
        logic._release()
        return TransitionCallbackReturn.SUCCESS
