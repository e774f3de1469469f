"""Plumbing shared by the bd_ros nodes: parameters from the schema, validation, ``main``.

* :func:`parameter_descriptor` / :func:`declare_from_schema`: each
  :class:`~bd_ros.config.ParamSpec` becomes one ``declare_parameter`` call whose
  ``ParameterDescriptor`` carries the description with units, the range and the read-only flag
  (the schema is the only list of parameters).
* :class:`SchemaParameters`: declares a node's parameters, validates the start-up set and every
  run-time change *as a whole* (the schema's rules, the core's rules via ``robot_from_values``
  and a node-specific check), answers ``SetParametersResult(successful=False, reason=...)``
  when a rule breaks, and hands the accepted set to the node at one known point
  (:meth:`take_update`), so a node works on a snapshot that never changes halfway through a
  callback.
* :class:`ThrottledWarnings`: one warning per kind of problem per period (a flood of bad commands
  logs once a second, and a different problem is not hidden behind the first).
* :func:`run_node`: the ``main`` of every node: ``--help`` parsed before ``rclpy.init`` (ROS
  arguments removed first), one executor, exit status 0 on SIGINT or SIGTERM (the process
  ends at the latest ``_EXIT_DEADLINE_S``, 4 s, after the context shuts down).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
import traceback
from typing import Any, Callable, Iterable, Mapping, Sequence

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from bd_ros.config import ParamSpec, validate_values

__all__ = ['parameter_descriptor', 'declare_from_schema', 'check_values',
           'SchemaParameters', 'ThrottledWarnings', 'schema_help', 'make_arg_parser',
           'rearm_control_timer',
           'run_node', 'EXIT_OK', 'EXIT_BAD_PARAMETERS']

#: Exit status of a node stopped by SIGINT/SIGTERM or a normal shutdown.
EXIT_OK = 0
#: Exit status when the start-up parameters break a rule (the reason goes to stderr).
EXIT_BAD_PARAMETERS = 2

_PARAM_TYPES = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
                bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING,
                list: ParameterType.PARAMETER_STRING_ARRAY,
                tuple: ParameterType.PARAMETER_DOUBLE_ARRAY}
_TYPE_NAMES = {float: 'floating-point', int: 'integer', bool: 'true/false', str: 'string',
               list: 'string-array', tuple: 'double-array'}
_INT64 = (-2 ** 63, 2 ** 63 - 1)
#: Wall seconds within which rclpy's signal thread shuts the context down after a signal.
_SIGNAL_SHUTDOWN_GRACE_S = 1.0

#: A node-specific rule on a whole parameter set: returns a reason, or ``None`` if it holds.
ValuesCheck = Callable[[Mapping[str, Any]], 'str | None']


def parameter_descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of ``spec``: type, description with units, range, read-only."""
    units = f' [{spec.units}]' if spec.units else ''
    extra = ''
    if spec.choices:
        extra = f' (one of: {", ".join(spec.choices)})'
    d = ParameterDescriptor(
        name=spec.name, type=_PARAM_TYPES[spec.type],
        description=f'{spec.description}{units}{extra}',
        additional_constraints=spec.range_text, read_only=spec.read_only)
    if spec.low is not None or spec.high is not None:
        if spec.type is float:
            d.floating_point_range = [FloatingPointRange(
                from_value=-math.inf if spec.low is None else float(spec.low),
                to_value=math.inf if spec.high is None else float(spec.high), step=0.0)]
        elif spec.type is int:
            d.integer_range = [IntegerRange(
                from_value=_INT64[0] if spec.low is None else int(spec.low),
                to_value=_INT64[1] if spec.high is None else int(spec.high), step=0)]
    return d


def declare_from_schema(node: Node, schema: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare every parameter of ``schema`` on ``node`` (overrides from ``--ros-args`` and
    ``--params-file`` apply); return the resulting values by name.

    Raises ``ValueError`` naming the parameter when an override has the wrong type or is out of
    range (rclpy's own exceptions carry less readable messages).
    """
    specs = list(schema)
    try:    # one call: a cell declares ten parameters per robot, one by one they take long
        declared = node.declare_parameters('', [_declaration(spec) for spec in specs])
    except Exception:
        # Declared up to the bad one: declare the rest one by one, which names it.
        declared = [node.get_parameter(spec.name) if node.has_parameter(spec.name)
                    else _declare_one(node, spec) for spec in specs]
    return {spec.name: (list(spec.default) if spec.type is list and p.value is None
                        else tuple(p.value) if spec.type is tuple else p.value)
            for spec, p in zip(specs, declared)}


def _declaration(spec: ParamSpec) -> tuple[str, Any, ParameterDescriptor]:
    """``(name, default, descriptor)`` of ``spec`` for ``declare_parameter(s)``."""
    default, descriptor = spec.default, parameter_descriptor(spec)
    if spec.type is tuple:
        default = [float(v) for v in default]
    if spec.type is list and not default:
        # rclpy takes an empty list for a byte array and would then refuse a string array
        # given at start; an unset parameter instead would empty every get_parameters
        # answer. So the type is left open (the schema checks the value).
        default, descriptor.dynamic_typing = [], True
    return spec.name, default, descriptor


def _declare_one(node: Node, spec: ParamSpec):
    """Declare one parameter; ``ValueError`` with a readable reason if its override is bad."""
    try:
        return node.declare_parameter(*_declaration(spec))
    except InvalidParameterTypeException as exc:
        hint = ' (write e.g. 1000.0, not 1000)' if spec.type is float else ''
        raise ValueError(f'{spec.name}: expected a {_TYPE_NAMES[spec.type]} value{hint}; '
                         f'{exc.args[0]}') from None
    except Exception as exc:  # InvalidParameterValueException (range) and the like
        raise ValueError(f'{spec.name}: {exc}') from None


def check_values(schema: Sequence[ParamSpec], values: Mapping[str, Any],
                 extra_check: ValuesCheck | None = None) -> dict[str, Any]:
    """Validate a complete parameter set; return it coerced, or raise ``ValueError``.

    The rules: each parameter's own (type, range, choices), the core's rules on the robot they
    describe (:func:`~bd_ros.config.robot_from_values`, e.g. the spheres must not overlap,
    ``delta < 1``), when the schema describes a robot, and ``extra_check`` (node-specific).
    """
    out = validate_values(schema, values)
    if 'radius1_m' in out:
        # Imported here: the recorder and replay nodes never describe a robot, and the core's
        # world (its compiled kernels) is slow to import.
        from bd_ros.config import robot_from_values
        robot = robot_from_values(out)          # RobotParams checks the SI rules ...
        robot.dimensionless()                   # ... Dimensionless the paper's groups
    if extra_check is not None:
        reason = extra_check(out)
        if reason:
            raise ValueError(reason)
    return out


def rearm_control_timer(node: Node, timer, changed: set, rate_hz: float,
                        callback: Callable[[], None]):
    """After a run-time parameter update of a controller node: the control timer re-created
    if ``control_rate_hz`` changed (returned; else ``timer``), and the applied names logged."""
    if 'control_rate_hz' in changed:
        node.destroy_timer(timer)
        timer = node.create_timer(1.0 / rate_hz, callback)
    node.get_logger().info(f'parameters applied: {", ".join(sorted(changed))}')
    return timer


def construction_problem(make: Callable[[Mapping[str, Any]], Any],
                         values: Mapping[str, Any]) -> str | None:
    """The reason ``make(values)`` refuses a parameter set (its ``ValueError``), or None: the
    whole-set check a node hands :class:`SchemaParameters` as ``extra_check``."""
    try:
        make(values)
    except ValueError as exc:
        return str(exc)
    return None


class SchemaParameters:
    """A node's parameters: declared from ``schema``, validated as a whole, applied at one point.

    Parameters
    ----------
    node : rclpy.node.Node
    schema : sequence of ParamSpec
    extra_check : callable, optional
        ``extra_check(values) -> reason or None``: a node-specific rule on the complete set
        (e.g. the initial forcing within the configured maxima).

    Raises
    ------
    ValueError
        If the start-up values (defaults and overrides) break a rule; the message names it.

    Attributes
    ----------
    values : dict
        The accepted set the node works on; replaced only by :meth:`take_update`.
    """

    def __init__(self, node: Node, schema: Sequence[ParamSpec],
                 extra_check: ValuesCheck | None = None):
        self._node, self._schema, self._extra_check = node, tuple(schema), extra_check
        self._names = {s.name for s in self._schema}
        declared = declare_from_schema(node, self._schema)
        self.values: dict[str, Any] = check_values(self._schema, declared, extra_check)
        # The latest accepted set (pending until take_update) and the names changed since;
        # the lock lets take_update run in another thread than the parameter services.
        self._lock = threading.Lock()
        self._accepted = dict(self.values)
        self._changed: set[str] = set()
        node.add_on_set_parameters_callback(self._on_set_parameters)

    @property
    def latest(self) -> Mapping[str, Any]:
        """The latest accepted set, including changes not yet taken by :meth:`take_update`
        (validate new commands against this)."""
        return self._accepted

    @property
    def pending(self) -> bool:
        """True if accepted changes wait for :meth:`take_update`."""
        return bool(self._changed)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        ours = [p for p in params if p.name in self._names]
        if not ours:
            return SetParametersResult(successful=True)   # someone else's (e.g. use_sim_time)
        with self._lock:
            merged = dict(self._accepted)
            for p in ours:
                merged[p.name] = p.value
            try:
                merged = check_values(self._schema, merged, self._extra_check)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            changed = {p.name for p in ours if merged[p.name] != self._accepted[p.name]}
            self._accepted = merged
            self._changed |= changed
        return SetParametersResult(successful=True)

    def take_update(self) -> set[str]:
        """Make the accepted changes current; return the names that changed (empty: none).

        Thread-safe: the node's worker may call it while the executor serves parameters.
        """
        if not self._changed:
            return set()
        with self._lock:
            changed, self._changed = self._changed, set()
            self.values = dict(self._accepted)
        return changed


class ThrottledWarnings:
    """Log a warning at most once per ``period_s`` (wall clock) for each ``key``."""

    def __init__(self, logger, period_s: float = 1.0):
        self._logger, self._period = logger, float(period_s)
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, key: str, message: str) -> bool:
        """Log ``message`` unless ``key`` was logged less than a period ago; True if logged."""
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self._period:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        n = self._suppressed.pop(key, 0)
        self._last[key] = now
        self._logger.warning(message + (f' ({n} more like it suppressed)' if n else ''))
        return True


def schema_help(schema: Iterable[ParamSpec]) -> str:
    """A parameter table for ``--help``."""
    lines = ['parameters (set with --ros-args -p name:=value or --params-file FILE):']
    for s in schema:
        default = repr(s.default) if s.type is str else f'{s.default!r}'.lower() \
            if s.type is bool else f'{s.default:g}' if s.type is float else str(s.default)
        if s.type is list:
            default = '[' + ', '.join(s.default) + ']'
        elif s.type is tuple:
            default = '[' + ', '.join(f'{v:g}' for v in s.default) + ']'
        units = f' {s.units}' if s.units else ''
        rng = f' {s.range_text}' if s.range_text else ''
        ro = ' (read-only)' if s.read_only else ''
        lines.append(f'  {s.name} = {default}{units}{rng}{ro}')
        lines.append(f'      {s.description}')
    return '\n'.join(lines)


def make_arg_parser(prog: str, description: str,
                    schema: Iterable[ParamSpec] = ()) -> argparse.ArgumentParser:
    """The node's argument parser (only ``--help``); the epilog lists the parameters."""
    return argparse.ArgumentParser(
        prog=prog, description=description, epilog=schema_help(schema) if schema else None,
        formatter_class=argparse.RawDescriptionHelpFormatter)


#: Longest wait of the executor between two checks that the context is still up (s).
_SPIN_WAKE_S = 0.25
#: Run as the program, a node whose context has shut down (SIGINT, SIGTERM) ends the process
#: this long after it at the latest, whatever its teardown still waits for (s).
_EXIT_DEADLINE_S = 4.0


def run_node(make_node: Callable[[], Node], prog: str, description: str,
             schema: Iterable[ParamSpec] = (), args: Sequence[str] | None = None) -> int:
    """Run one node until SIGINT/SIGTERM or shutdown; return the exit status.

    ``--help`` (and any non-ROS argument error) is handled by argparse before ``rclpy.init``,
    so ``dynamics_node --help`` needs no ROS graph. ``make_node()`` runs after ``rclpy.init``
    (on the default context, the one rclpy's signal handlers shut down); a
    ``ValueError`` from it (bad parameters) is printed as one line and gives
    :data:`EXIT_BAD_PARAMETERS`. rclpy's signal handlers (SIGINT and SIGTERM) shut the context
    down, which wakes the executor; the node and the context are then destroyed and the status
    is 0.

    Run as the program (``args`` None), it ends the process with ``os._exit`` once every ROS
    resource is released: the interpreter's own teardown of numpy and scipy is slow enough that
    a supervisor sending SIGTERM would wait for it. With ``args`` given (in-process, e.g. a test)
    it returns normally.
    """
    argv = list(sys.argv if args is None else args)
    fast_exit = args is None
    make_arg_parser(prog, description, schema).parse_args(
        rclpy.utilities.remove_ros_args(argv)[1:])
    # The default context: rclpy's SIGINT/SIGTERM handlers shut down that one.
    rclpy.init(args=argv)
    context = rclpy.utilities.get_default_context()
    status = EXIT_OK
    node = None
    try:
        try:
            node = make_node()
        except ValueError as exc:
            print(f'{prog}: {exc}', file=sys.stderr)
            status = EXIT_BAD_PARAMETERS
            return status
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        if fast_exit:
            context.on_shutdown(lambda: _arm_exit_deadline(node))
        try:
            # Waits of at most _SPIN_WAKE_S, not one endless wait: if a shutdown's wake-up of
            # the wait is ever lost, the node still exits, that much later (a cell node once
            # stayed in its wait after SIGINT, started by a shell that ignored SIGINT).
            while context.ok():
                executor.spin_once(timeout_sec=_SPIN_WAKE_S)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:
            # A callback that was running when the signal shut the context down fails on its
            # next publish; that is part of a clean shutdown, anything else is not. rclpy shuts
            # the context down from its own thread, and Python's SIGINT handler (which rclpy's
            # calls too) can strike first, inside a take, as a RuntimeError: so the context is
            # given a moment to shut down before the exception counts as a failure.
            if not _shut_down_within(context, _SIGNAL_SHUTDOWN_GRACE_S):
                raise
        finally:
            executor.shutdown(timeout_sec=0.5)
        # A node whose own work failed (and shut the context down) says so in its exit_status.
        status = getattr(node, 'exit_status', EXIT_OK)
        return status
    except KeyboardInterrupt:
        return status
    except BaseException:
        status = 1
        if fast_exit:
            traceback.print_exc()   # os._exit below would swallow it
        raise
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - best effort at exit, the status is what matters
                pass
        context.try_shutdown()
        if fast_exit:
            context.destroy()       # the DDS participant leaves the graph properly
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(status)


def _arm_exit_deadline(node) -> None:
    """End the process _EXIT_DEADLINE_S from now with the node's exit status, unless it
    has ended by then (a teardown stuck in the middleware must not keep a stopped node)."""
    def deadline():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(getattr(node, 'exit_status', EXIT_OK))
    timer = threading.Timer(_EXIT_DEADLINE_S, deadline)
    timer.daemon = True
    timer.start()


def _shut_down_within(context, timeout_s: float) -> bool:
    """True once ``context`` is shut down, False if it is still up after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while context.ok():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True
