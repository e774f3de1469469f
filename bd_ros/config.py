"""One schema for every parameter of the package, declared once.

The same declarations serve three readers:

* the ROS nodes (:func:`bd_ros.nodes.common.declare_from_schema` turns each entry into a
  ``declare_parameter`` call with a ``ParameterDescriptor`` carrying description, units and range);
* ``config/*.yaml`` in ``--ros-args --params-file`` form (``<node>: ros__parameters: {...}``), read
  by :func:`load_params_file` for ``bd-sim`` and the demo, so that a node and ``bd-sim`` given the
  same file simulate the same robot;
* the README's parameter tables (a test checks that they match).

No rclpy here: this module is plain Python, like the core.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import yaml

__all__ = [
    'ParamSpec', 'ROBOT_PARAMS', 'DYNAMICS_PARAMS', 'CONTROLLER_PARAMS', 'RECORDER_PARAMS',
    'CELL_CONTROLLER_PARAMS', 'NODE_SCHEMAS',
    'defaults', 'validate_values', 'read_yaml', 'load_params_file', 'robot_from_values',
    'CELL_ROBOT_FIELDS', 'CELL_MODEL_FIELDS', 'NESTED_FIELDS', 'check_robot_names',
    'cell_robot_params', 'cell_params', 'cell_values', 'check_nested_names',
]


@dataclass(frozen=True)
class ParamSpec:
    """A parameter: name, type, default, description, units and bounds.

    ``type`` is one of ``float``, ``int``, ``bool``, ``str``, ``list`` for a list of strings
    (a ROS string array; its default is a tuple, values are lists), or ``tuple`` for a
    fixed-length array of numbers (a ROS double array of the default's length; values are
    tuples of floats). ``low``/``high`` bound numbers
    (inclusive), ``choices`` restricts strings. ``read_only`` parameters cannot change at run time.
    """

    name: str
    type: type
    default: Any
    description: str
    units: str = ''
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False

    def check(self, value: Any) -> Any:
        """Return ``value`` coerced to this type, or raise ``ValueError`` naming the rule."""
        t = self.type
        if t is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f'{self.name}: expected a number, got {value!r}')
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f'{self.name}: must be finite, got {value!r}')
        elif t is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f'{self.name}: expected an integer, got {value!r}')
        elif t is bool:
            if not isinstance(value, bool):
                raise ValueError(f'{self.name}: expected true or false, got {value!r}')
        elif t is str:
            if not isinstance(value, str):
                raise ValueError(f'{self.name}: expected a string, got {value!r}')
            if self.choices and value not in self.choices:
                raise ValueError(f'{self.name}: must be one of {", ".join(self.choices)}, '
                                 f'got {value!r}')
        elif t is list:
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str)
                                                               for v in value):
                raise ValueError(f'{self.name}: expected a list of strings, got {value!r}')
            value = list(value)
        elif t is tuple:
            if (not isinstance(value, (list, tuple)) or len(value) != len(self.default)
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                               and math.isfinite(v) for v in value)):
                raise ValueError(f'{self.name}: expected {len(self.default)} finite numbers, '
                                 f'got {value!r}')
            value = tuple(float(v) for v in value)
            for v in value:
                if (self.low is not None and v < self.low) or (
                        self.high is not None and v > self.high):
                    raise ValueError(f'{self.name}: each value must be in {self.range_text} '
                                     f'{self.units}, got {value!r}'.replace('  ', ' '))
        if t in (float, int):
            if self.low is not None and value < self.low:
                raise ValueError(f'{self.name}: must be >= {_number_text(self.low)} '
                                 f'{self.units}, got {value!r}'.replace('  ', ' '))
            if self.high is not None and value > self.high:
                raise ValueError(f'{self.name}: must be <= {_number_text(self.high)} '
                                 f'{self.units}, got {value!r}'.replace('  ', ' '))
        return value

    @property
    def range_text(self) -> str:
        if self.choices:
            return ', '.join(self.choices)
        if self.low is None and self.high is None:
            return ''
        lo = '-inf' if self.low is None else _number_text(self.low)
        hi = 'inf' if self.high is None else _number_text(self.high)
        return f'[{lo}, {hi}]'


def _number_text(v) -> str:
    """``f'{v:g}'``, or every digit of an integer that ``g`` would round (e.g. 1 << 30)."""
    text = f'{v:g}'
    if isinstance(v, int) and not isinstance(v, bool) and float(text) != v:
        return str(v)
    return text


def _f(name, default, description, units='', low=None, high=None, read_only=False):
    return ParamSpec(name, float, float(default), description, units, low, high, (), read_only)


# The default robot: a physically plausible micro-robot (physics.md section 1 scales).
# Spheres of 26 um and 14 um radius in water, 1.5 mm apart (delta = 0.01), in a container
# vibrating at 20 Hz; sphere 1 is 1.11 g/cm^3 dense, sphere 2 0.30 g/cm^3 (hollow glass), so
# M = 8e-12 kg each way (neutral buoyancy) and m = M/F = 1.1e-4. A forcing of 200 m/s^2 then gives
# m*|g| = 0.023 (well inside the averaged model's range) and speeds of a fraction of a um/s.
ROBOT_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('robot_type', str, 'spring',
              'spring: spheres linked by a spring of stiffness stiffness_n_m; '
              'rod: rod of prescribed length L + rod_amplitude_m sin(omega t)',
              choices=('spring', 'rod'), read_only=True),
    _f('radius1_m', 26e-6, 'radius R1 of sphere 1 (the heavier one; the axis points to it)',
       'm', 1e-12, 1.0),
    _f('radius2_m', 14e-6, 'radius R2 of sphere 2 (the lighter one)', 'm', 1e-12, 1.0),
    _f('rest_length_m', 1.5e-3, 'rest distance L between the sphere centres', 'm', 1e-12, 10.0),
    _f('viscosity_pa_s', 1.0e-3, 'dynamic viscosity eta of the fluid', 'Pa s', 1e-9, 1e6),
    _f('omega_rad_s', 2 * math.pi * 20, 'angular frequency omega of the fluid oscillation',
       'rad/s', 1e-9, 1e9),
    _f('excess_mass_kg', 8e-12,
       'excess mass M of sphere 1 over the fluid it displaces (sphere 2 has -M)', 'kg',
       0.0, 1.0),
    _f('stiffness_n_m', 9.5e-6,
       'spring stiffness (spring robot); the initial value, forcing commands change it',
       'N/m', 0.0, 1e6),
    _f('rod_amplitude_m', 75e-6,
       'amplitude of the rod length oscillation (rod robot); initial value', 'm', 0.0, 10.0),
)

_MODEL = ParamSpec('model', str, 'averaged',
                   'averaged: corrected averaged model (physics.md sec. 3); printed: the paper\'s '
                   'eq. X-phi-final as printed; full: direct simulation of every forcing period',
                   choices=('averaged', 'printed', 'full'))

DYNAMICS_PARAMS: tuple[ParamSpec, ...] = ROBOT_PARAMS + (
    _MODEL,
    _f('forcing_a_m_s2', 0.0, 'initial forcing amplitude a: g_x = -a sin(omega t)', 'm/s^2',
       -1e6, 1e6),
    _f('forcing_b_m_s2', 0.0, 'initial forcing amplitude b: g_y = b cos(omega t)', 'm/s^2',
       -1e6, 1e6),
    _f('max_amplitude_m_s2', 500.0, 'forcing commands with |a| or |b| above this are rejected',
       'm/s^2', 0.0, 1e6),
    _f('max_stiffness_n_m', 1e-3, 'forcing commands with a stiffness above this are rejected',
       'N/m', 0.0, 1e6),
    _f('max_rod_amplitude_m', 3e-4,
       'rod robot: commands with a rod amplitude above this are rejected', 'm', 0.0, 10.0),
    _f('initial_x_m', 0.0, 'initial x of the centre of reaction, in the odom frame', 'm'),
    _f('initial_y_m', 0.0, 'initial y of the centre of reaction, in the odom frame', 'm'),
    _f('initial_heading_rad', 0.0,
       'initial heading phi (yaw: axis from sphere 2 to sphere 1), counter-clockwise from +x',
       'rad', -100.0, 100.0),
    _f('update_rate_hz', 50.0, 'integration ticks and pose/twist/odom publications per second '
       'of the node clock (with publish_clock, at most max_tick_rate_hz per wall-clock second); '
       'a machine too slow for it skips ticks (achieved_tick_rate_hz in /diagnostics)',
       'Hz', 0.1, 10000.0),
    ParamSpec('odom_frame_id', str, 'odom', 'frame of the published poses'),
    ParamSpec('base_frame_id', str, 'base_link',
              'robot frame: x along the axis (sphere 2 to 1), y along sigma'),
    ParamSpec('publish_clock', bool, False,
              'own time: publish /clock advancing real_time_factor times the wall clock',
              read_only=True),
    _f('real_time_factor', 1.0,
       'simulated seconds per wall-clock second when publish_clock; when update_rate_hz times '
       'this exceeds max_tick_rate_hz, each tick integrates real_time_factor / '
       'max_tick_rate_hz simulated seconds, so pose/twist/odom stamps come that far apart '
       '(more than 1 / update_rate_hz; the state is exact at each); a model too slow for the '
       'factor (the full one) slows simulated time down and says so once in the log '
       '(achieved_real_time_factor in /diagnostics)', '', 1e-3, 1e6),
    _f('max_tick_rate_hz', 500.0,
       'with publish_clock: most ticks (and /clock steps) per wall-clock second, what the node '
       'and its subscribers (controller, recorder) sustain without loss', 'Hz', 1.0, 10000.0),
    _f('marker_rate_hz', 5.0, 'rate of the markers topic (0 disables); per second of the node '
       'clock and at most as many per wall-clock second', 'Hz', 0.0, 1000.0),
    _f('path_rate_hz', 2.0, 'rate of appending to and publishing the path topic (0 disables); '
       'per second of the node clock and at most as many per wall-clock second', 'Hz', 0.0,
       1000.0),
    ParamSpec('path_max_length', int, 2000, 'poses kept in the published path', '', 1, 1000000),
    _f('diagnostics_rate_hz', 1.0, 'rate of /diagnostics (0 disables); per second of the node '
       'clock and at most as many per wall-clock second', 'Hz', 0.0, 100.0),
    _f('forcing_timeout_s', 0.0,
       '0 = a command holds forever; otherwise zero forcing after this long without one (a '
       'running forcing_schedule counts as one until its end)', 's', 0.0, 1e9),
    ParamSpec('schedule_end', str, 'zero',
              'when a forcing_schedule runs out: zero (a = b = 0, the robots stop) or hold '
              '(its last point\'s forcing stays)', choices=('zero', 'hold')),
    ParamSpec('lockstep', bool, False,
              'with publish_clock: simulated time stops at the end of the latest '
              'forcing_schedule (after publishing the state there) until the next arrives, '
              'and at the start until the first (repeating the state there once a wall '
              'second); real_time_factor is then the most it runs. Single forcing commands '
              'are never waited for'),
    _f('lockstep_timeout_s', 10.0,
       'lockstep: wall seconds to wait for the next schedule before going on with zero '
       'forcing (at the start: with the forcing in force; logged; 0: wait for ever)', 's',
       0.0, 1e6),
    _f('temperature_k', 0.0,
       'temperature of the fluid: thermal noise of the robots (docs/noise.md); 0 = none, '
       'the deterministic model exactly', 'K', 0.0, 1e4),
    ParamSpec('noise_seed', int, 0,
              'seed of the thermal noise and of the tracker: the same seed and commands give '
              'the same trajectory at any update_rate_hz', '', 0, 2 ** 32 - 1),
    _f('noise_step_s', 1e-3,
       'step of the noise grid in simulated time (the thermal term is constant over a step); '
       'well below the robot\'s time constants', 's', 1e-6, 10.0),
    ParamSpec('background_velocity_m_s', tuple, (0.0, 0.0),
              'background flow [vx, vy] of the fluid, added to every robot', 'm/s', -1.0, 1.0),
    _f('tracking_rate_hz', 0.0,
       'frames per second of the simulated tracker publishing tracked_pose (0 = off)', 'Hz',
       0.0, 1000.0),
    _f('tracking_position_noise_m', 0.0,
       'standard deviation of the tracker\'s position error, per axis', 'm', 0.0, 1.0),
    _f('tracking_heading_noise_rad', 0.0,
       'standard deviation of the tracker\'s heading error', 'rad', 0.0, math.pi),
    _f('tracking_latency_s', 0.0,
       'tracker delay: a tracked_pose is published this long after its stamp (the capture '
       'time)', 's', 0.0, 10.0),
    _f('tracking_dropout', 0.0, 'probability that a tracker frame is lost', '', 0.0, 1.0),
    ParamSpec('robots', list, (),
              'a fluid cell: names of the robots sharing the one forcing, each built by the '
              'nested parameters NAME.radius1_m etc. (defaults: the top-level values); the '
              'forcing\'s third value is then the stiffness (spring i gets NAME.stiffness_scale '
              'times it); empty: one robot', read_only=True),
    ParamSpec('robot_topics', bool, True,
              'cell: per-robot NAME/pose, NAME/twist, NAME/odom, NAME/initialpose, markers '
              'and one diagnostics status per robot; false (large cells): the poses topic and '
              'the cell status only', read_only=True),
    ParamSpec('foxglove_port', int, 0,
              'live view: serve the scene to the Foxglove app on this TCP port (0 = off; the '
              'app\'s default is 8765); needs the extra bd_ros[view]', '', 0, 65535,
              read_only=True),
    ParamSpec('foxglove_host', str, '127.0.0.1',
              'live view: address it listens on; 127.0.0.1 = this machine only, 0.0.0.0 = '
              'every network interface (whoever reaches it sees the robots; it takes no '
              'commands)', read_only=True),
)

#: A robot name of a cell: one ROS name token (it becomes a sub-namespace of the node).
ROBOT_NAME_PATTERN = re.compile(r'[A-Za-z][A-Za-z0-9_]*')
#: The nested parameters of each robot of a cell (``NAME.field``): its build and start pose.
CELL_ROBOT_FIELDS = ('robot_type', 'radius1_m', 'radius2_m', 'rest_length_m', 'excess_mass_kg',
                     'stiffness_scale', 'rod_amplitude_m', 'initial_x_m', 'initial_y_m',
                     'initial_heading_rad')
#: The nested parameters of a controller's model of each robot of a cell (its build only).
CELL_MODEL_FIELDS = ('robot_type', 'radius1_m', 'radius2_m', 'rest_length_m', 'excess_mass_kg',
                     'stiffness_scale')
_STIFFNESS_SCALE = _f('stiffness_scale', 1.0,
                      'the spring\'s stiffness relative to the commanded one (spring robot)',
                      '', 0.0, 1e6)


def check_robot_names(names: Iterable[str]) -> list[str]:
    """The robot names of a cell, or ``ValueError`` naming the first that is not a ROS name
    token or appears twice."""
    out: list[str] = []
    for name in names:
        if not isinstance(name, str) or not ROBOT_NAME_PATTERN.fullmatch(name) \
                or '__' in name:
            raise ValueError(f'robots: {name!r} is not a valid robot name (a letter, then '
                             f'letters, digits or single underscores)')
        if name in out:
            raise ValueError(f'robots: {name!r} appears twice')
        out.append(name)
    return out


def check_nested_names(robots: Iterable[str], keys: Iterable[str]) -> None:
    """``ValueError`` naming the first dotted parameter name among ``keys`` whose first part is
    not one of ``robots`` (rclpy's own ``qos_overrides.`` names excepted)."""
    names = check_robot_names(robots)
    for key in keys:
        head = key.split('.', 1)[0]
        if '.' in key and head != 'qos_overrides' and head not in names:
            raise ValueError(f'{key}: unknown robot {head!r} (robots: '
                             f'{", ".join(names) or "none"})')


def cell_robot_params(name: str, values: Mapping[str, Any],
                      fields: tuple[str, ...] = CELL_ROBOT_FIELDS) -> tuple[ParamSpec, ...]:
    """The nested parameters ``name.field`` (each of ``fields``) of one robot of a cell, with
    the type, units and range of the top-level parameter of that field and its value in
    ``values`` as default (``stiffness_scale``: 1)."""
    specs = {p.name: p for p in DYNAMICS_PARAMS}
    specs['stiffness_scale'] = _STIFFNESS_SCALE
    out = []
    for field in fields:
        spec = specs[field]
        default = spec.default if field == 'stiffness_scale' else values[field]
        out.append(dataclasses.replace(spec, name=f'{name}.{field}', default=default,
                                       description=f'robot {name}: {spec.description}'))
    return tuple(out)


def cell_params(values: Mapping[str, Any],
                fields: tuple[str, ...] = CELL_ROBOT_FIELDS) -> tuple[ParamSpec, ...]:
    """The nested parameters (each of ``fields``) of every robot in ``values['robots']``
    (empty: none)."""
    return tuple(spec for name in check_robot_names(values.get('robots', ()))
                 for spec in cell_robot_params(name, values, fields))

CONTROLLER_PARAMS: tuple[ParamSpec, ...] = ROBOT_PARAMS + (
    _f('max_amplitude_m_s2', 300.0, 'bound on |a| and |b| of commanded forcings', 'm/s^2',
       0.0, 1e6),
    _f('min_stiffness_n_m', 1e-8, 'lower bound on the commanded stiffness', 'N/m', 0.0, 1e6),
    _f('max_stiffness_n_m', 1e-3, 'upper bound on the commanded stiffness', 'N/m', 0.0, 1e6),
    ParamSpec('speed_mode', str, 'fastest',
              'fastest: the largest speed within the bounds; set: travel at target_speed_m_s',
              choices=('fastest', 'set')),
    _f('target_speed_m_s', 1e-7, 'wanted speed when speed_mode is set', 'm/s', 0.0, 1.0),
    _f('control_rate_hz', 10.0, 'control updates per second (node clock); on simulated time '
       'whose /clock steps less often than this per simulated second, fewer (the rate achieved '
       'is achieved_control_rate_hz in ~/status and /diagnostics)', 'Hz', 0.1, 1000.0),
    _f('heading_tolerance_rad', math.radians(1.0), 'heading counted as reached within this',
       'rad', 0.0, math.pi),
    _f('course_tolerance_rad', math.radians(1.0), 'course counted as reached within this', 'rad',
       0.0, math.pi),
    _f('goal_tolerance_m', 20e-6, 'goal_pose counted as reached within this distance', 'm',
       0.0, 10.0),
    ParamSpec('travel_side', int, 0,
              'for heading goals: the side to travel, +1 along +sigma (heading + 90 deg), -1 '
              'along -sigma, 0 either; the heading fixes the side, so a heading whose side is '
              'not this one is reported infeasible (and still held)',
              '', -1, 1),
    ParamSpec('pose_source', str, 'pose',
              'pose: the dynamics node\'s exact pose; tracked_pose: the simulated tracker\'s '
              '(noisy, delayed, stamped at capture)', choices=('pose', 'tracked_pose'),
              read_only=True),
    ParamSpec('arrival_action', str, 'zero_forcing',
              'what to do on reaching goal_pose: zero_forcing stops the robot',
              choices=('zero_forcing', 'hold')),
    _f('schedule_horizon_s', 30.0,
       'each update\'s forcing is sent as a forcing_schedule holding it this long, then zero: '
       'a controller that stops leaves the robot moving at most this long (without lockstep; '
       'at least one control period). Long enough that a controller held up for a moment on '
       'a loaded machine does not stop the robot between its updates at a high real-time '
       'factor', 's', 0.01, 1e5),
    ParamSpec('lockstep', bool, False,
              'the dynamics node runs in lockstep: each update commands exactly one control '
              'period and the next is made from the pose at its end (pose_source pose), so the '
              'loop is the same at any real-time factor'),
)

#: What the recorder subscribes to by default: everything the dynamics node and the heading
#: controller publish and subscribe, and /clock when a node owns time.
RECORDER_DEFAULT_TOPICS = ('forcing', 'forcing_schedule', 'forcing_applied', 'pose', 'twist',
                           'odom', 'poses', 'goals',
                           'heading_goal', 'course_goal', 'goal_pose', '/diagnostics',
                           'heading_controller_node/status', 'cell_controller_node/status',
                           'tracked_pose', '/clock')
#: The nodes whose parameters the recorder asks for and stores in the log by default.
RECORDER_DEFAULT_QUERY_NODES = ('dynamics_node', 'heading_controller_node')

RECORDER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec('topics', list, RECORDER_DEFAULT_TOPICS,
              'topics to record (relative names resolve in the node namespace); an entry '
              're:REGEX records every topic whose fully qualified name matches REGEX (e.g. '
              're:/cell/.* for all of a cell in /cell); a topic appearing late is picked up by '
              'the rescan', read_only=True),
    ParamSpec('output', str, '',
              'bag directory (or .mcap file with output_format mcap); default '
              'bd_run_<date>_<time> in the working directory', read_only=True),
    ParamSpec('output_format', str, 'bag',
              'bag: rosbag2 directory with metadata.yaml; mcap: a bare .mcap file',
              choices=('bag', 'mcap'), read_only=True),
    _f('chunk_duration_s', 1.0,
       'longest chunk: at most this much data is lost when the recorder is killed', 's',
       0.01, 60.0, read_only=True),
    ParamSpec('chunk_size_bytes', int, 4 << 20, 'largest uncompressed chunk', 'bytes',
              1024, 1 << 30, read_only=True),
    ParamSpec('compression', str, 'zstd', 'chunk compression', choices=('zstd', 'lz4', 'none'),
              read_only=True),
    _f('rescan_period_s', 0.5, 'period of the graph rescan for new topics', 's', 0.05, 60.0,
       read_only=True),
    ParamSpec('queue_depth', int, 1000, 'subscription history depth', 'messages', 1, 100000,
              read_only=True),
    ParamSpec('run_config_file', str, '',
              'parameter YAML (--params-file form) the robot nodes were started with; stored '
              'in the log', read_only=True),
    ParamSpec('query_nodes', list, RECORDER_DEFAULT_QUERY_NODES,
              'nodes whose parameters are asked for and stored in the log', read_only=True),
)

_CONTROLLER_SPECS = {p.name: p for p in CONTROLLER_PARAMS}
_ROBOTS = next(p for p in DYNAMICS_PARAMS if p.name == 'robots')

#: The cell controller: the top-level robot (the default of every robot's nested build
#: parameters NAME.radius1_m etc., CELL_MODEL_FIELDS, declared from ``robots`` at start), the
#: heading controller's bounds and tolerances, and the planner's settings.
CELL_CONTROLLER_PARAMS: tuple[ParamSpec, ...] = ROBOT_PARAMS + (
    dataclasses.replace(
        _ROBOTS, default=(),
        description='names of the robots of the cell, in the dynamics node\'s order; the '
                    'controller\'s model of each is built by the nested parameters '
                    'NAME.radius1_m, NAME.stiffness_scale etc. (defaults: the top-level '
                    'values), spring robots only'),
    ParamSpec('pose_source', str, 'poses',
              'poses: the cell\'s poses (PoseArray, robots in order); pose: each robot\'s '
              'NAME/pose', choices=('poses', 'pose'), read_only=True),
    _CONTROLLER_SPECS['max_amplitude_m_s2'],
    dataclasses.replace(_CONTROLLER_SPECS['min_stiffness_n_m'], default=1e-7),
    dataclasses.replace(_CONTROLLER_SPECS['max_stiffness_n_m'], default=1e-4),
    dataclasses.replace(_CONTROLLER_SPECS['control_rate_hz'], default=0.5, high=100.0),
    dataclasses.replace(
        _CONTROLLER_SPECS['goal_tolerance_m'], default=5e-6, low=1e-9,
        description='a robot counts as at its NAME/goal_pose within this distance; the '
                    'forcing is zero once every robot with a goal is'),
    ParamSpec('planning_candidates', int, 8,
              'most candidate plans a fresh plan refines through the model, best first (the '
              'plan under way counts as one; 8: all of them, 1: the best only): work, not '
              'wall time, so a plan depends only on its inputs', '', 1, 64),
    _f('schedule_horizon_s', 10.0,
       'simulated seconds of the plan sent as one forcing_schedule; re-planned from the poses '
       'at its end. A controller that dies leaves the robots moving at most this long', 's',
       0.1, 1e5),
    _f('full_replan_interval_s', 10.0,
       'least time between two fresh plans while the plan under way is predicted to miss '
       '(in between it is only refined)', 's', 0.0, 1e6),
    ParamSpec('planner_seed', int, 0, 'seed of the planner\'s random candidate plans', '',
              0, 2 ** 31 - 1),
)

NODE_SCHEMAS: dict[str, tuple[ParamSpec, ...]] = {
    'dynamics_node': DYNAMICS_PARAMS,
    'heading_controller_node': CONTROLLER_PARAMS,
    'cell_controller_node': CELL_CONTROLLER_PARAMS,
    'recorder_node': RECORDER_PARAMS,
}
#: The nested parameters of each robot, per node with a ``robots`` parameter.
NESTED_FIELDS: dict[str, tuple[str, ...]] = {
    'dynamics_node': CELL_ROBOT_FIELDS,
    'cell_controller_node': CELL_MODEL_FIELDS,
}


def defaults(schema: Iterable[ParamSpec]) -> dict[str, Any]:
    """Default value of every parameter in ``schema``."""
    return {p.name: p.default for p in schema}


def validate_values(schema: Iterable[ParamSpec], values: Mapping[str, Any]) -> dict[str, Any]:
    """Check ``values`` against ``schema``; return the complete, coerced set.

    Missing names take their defaults. Unknown names and values breaking a rule raise
    ``ValueError`` naming the parameter. Cross-parameter rules of the robot (``delta < 1`` and
    the like) are the core's: see :func:`robot_from_values`.
    """
    specs = {p.name: p for p in schema}
    unknown = sorted(set(values) - set(specs))
    if unknown:
        raise ValueError(f'unknown parameter(s): {", ".join(unknown)}')
    out = defaults(specs.values())
    for name, value in values.items():
        spec = specs[name]
        if spec.type is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if spec.type is tuple and not isinstance(value, (str, bytes)) and hasattr(
                value, '__len__') and not isinstance(value, (list, tuple)):
            value = list(value)         # rclpy gives a double array as array.array
        out[name] = spec.check(value)
    return out


def read_yaml(path: str) -> Any:
    """Parse a YAML file; ``ValueError`` with a one-line message if unreadable or malformed."""
    try:
        with open(path, encoding='utf-8') as f:
            return yaml.safe_load(f)
    except OSError as exc:
        raise ValueError(f'cannot read {path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        raise ValueError(f'{path}: malformed YAML{where}') from None


def load_params_file(path: str, node_name: str = 'dynamics_node') -> dict[str, Any]:
    """Read a ``--params-file`` YAML and return the validated parameters of ``node_name``.

    Accepts the ROS 2 forms ``node_name: {ros__parameters: {...}}``, ``/**: {ros__parameters:}``
    (wildcard, merged first) and namespaced ``/ns/node_name``. Raises ``ValueError`` with a
    one-line message for malformed files.
    """
    doc = read_yaml(path)
    if not isinstance(doc, dict):
        raise ValueError(f'{path}: expected a mapping of node names to ros__parameters')
    merged: dict[str, Any] = {}
    matched = False
    for key in ('/**', '**', node_name, '/' + node_name):
        for k, section in doc.items():
            if k == key or (key == node_name and str(k).endswith('/' + node_name)):
                if not isinstance(section, dict) or 'ros__parameters' not in section:
                    raise ValueError(f'{path}: section {k!r} has no ros__parameters')
                params = section['ros__parameters'] or {}
                if not isinstance(params, dict):
                    raise ValueError(f'{path}: {k}.ros__parameters must be a mapping')
                merged.update(_flatten(params))
                matched = True
    if not matched:
        raise ValueError(f'{path}: no section for {node_name} (nor /**)')
    schema = NODE_SCHEMAS[node_name]
    known = {p.name for p in schema}
    # Parameters a node does not declare (e.g. use_sim_time) are not ours to validate.
    ours = {k: v for k, v in merged.items() if k in known}
    values = validate_values(schema, ours)
    if node_name in NESTED_FIELDS:
        try:
            values.update(cell_values(merged, values, NESTED_FIELDS[node_name]))
        except ValueError as exc:
            raise ValueError(f'{path}: {exc}') from None
    return values


def _flatten(params: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested mappings as the dotted names ROS gives them (``r1: {radius1_m: x}`` is
    ``r1.radius1_m``)."""
    out: dict[str, Any] = {}
    for k, v in params.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f'{prefix}{k}.'))
        else:
            out[f'{prefix}{k}'] = v
    return out


def cell_values(params: Mapping[str, Any], values: Mapping[str, Any],
                fields: tuple[str, ...] = CELL_ROBOT_FIELDS) -> dict[str, Any]:
    """The validated nested parameters (``NAME.field``, each of ``fields``) of the robots in
    ``values['robots']`` among ``params`` (dotted names); ``ValueError`` naming an unknown
    robot or a bad value."""
    check_nested_names(values['robots'], params)
    schema = cell_params(values, fields)
    known = {p.name for p in schema}
    return validate_values(schema, {k: v for k, v in params.items() if k in known})


def __getattr__(name: str):
    """``robot_from_values`` is the core's :func:`bd_ros.core.world.build.robot_from_values`
    (the robot from parameter values), here for the nodes and tools: the core loads on its
    first use, not with the schema."""
    if name == 'robot_from_values':
        from bd_ros.core.world.build import robot_from_values
        return robot_from_values
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


def markdown_table(schema: Iterable[ParamSpec]) -> str:
    """The README's parameter table for ``schema`` (a test keeps the README in step)."""
    rows = ['| name | type | default | units | range | description |',
            '|---|---|---|---|---|---|']
    for p in schema:
        if p.type is list:
            default = '[' + ', '.join(p.default) + ']'
        elif p.type is tuple:
            default = '[' + ', '.join(_number_text(v) for v in p.default) + ']'
        else:
            default = repr(p.default) if p.type is str else (
                str(p.default).lower() if p.type is bool else _number_text(p.default))
        ro = ' (read-only)' if p.read_only else ''
        type_name = {list: 'str[]', tuple: 'float[]'}.get(p.type, p.type.__name__)
        rows.append(f'| `{p.name}` | {type_name} | {default} | {p.units} | '
                    f'{p.range_text} | {p.description}{ro} |')
    return '\n'.join(rows)


def _main(argv=None) -> int:
    """``python -m bd_ros.config``: print the README's parameter tables."""
    for node, schema in NODE_SCHEMAS.items():
        print(f'### `{node}`\n')
        print(f'<!-- params:{node} -->')
        print(markdown_table(schema))
        print(f'<!-- /params:{node} -->\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(_main())
