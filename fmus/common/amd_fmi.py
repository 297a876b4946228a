"""FMI 2.0 support shared by the amd-cosim FMUs (pythonfmu 0.7).

``amd-cosim build`` copies this file into each FMU under a private name
(``amd_plant_fmi``, ``amd_estimator_fmi``, ...), next to a private copy of the
physics core, so every FMU is self-contained and two FMUs loaded into one
Python interpreter never share a module by accident. The parameter ports the
FMUs share (the structural model, the actuator limits) are declared by
``amd_declare.py`` (copied the same way, as ``<module>_declare``) through
:meth:`AmdSlave.port`.

What pythonfmu 0.7 leaves out and this module supplies:

* units: ``unit`` on each Real and the ``UnitDefinitions`` they need;
* ``ModelStructure``: outputs with their true input dependencies (``""`` when
  an output does not depend directly on any input, which removes false
  algebraic loops in a master), and ``InitialUnknowns``;
* exception safety: pythonfmu turns any Python exception into fmi2Fatal.
  ``do_step`` here catches it, logs the cause through the FMI logger with
  status error, and returns fmi2Discard, so the master can stop cleanly and
  keep its results; a refused initialisation or a host's call with a wrong
  value reference or type is logged at status error and latched, so the next
  step is discarded with the same message (under amd-cosim's export library
  those calls return fmi2Error themselves: :class:`_Bridge`);
* fmi2Warning (under amd-cosim's export library): a step that logged a
  warning, or whose input guard refused an input (the step went on with the
  last valid value, or without the measurement), ends with fmi2Warning; a
  refused input not yet logged in that step gets a log line naming it and its
  value (:meth:`AmdSlave.input_refused`).

The slave class must be written ``class Name(Fmi2Slave):`` in the FMU's
module (pythonfmu's C loader finds the class with that pattern), so the
modules import :class:`AmdSlave` under the name ``Fmi2Slave``.
"""
from __future__ import annotations

import copy
import ctypes
import hashlib
import importlib
import os
import pickle
import shutil
import sys
import tempfile
import traceback
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement

import numpy as np

from pythonfmu import Fmi2Slave as _PythonFmuSlave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

#: base-unit exponents (kg, m, s, rad) of every unit an FMU port may carry
UNIT_DEFINITIONS = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "m2/s3": {"m": 2, "s": -3},
    "N": {"kg": 1, "m": 1, "s": -2},
    "kg": {"kg": 1},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "J": {"kg": 1, "m": 2, "s": -2},
    "1/s": {"s": -1},
    "s/m": {"s": 1, "m": -1},
    "m/s3": {"m": 1, "s": -3},
    "N/s": {"kg": 1, "m": 1, "s": -3},
}

PARAMETER, INPUT, OUTPUT, CALCULATED = "parameter", "input", "output", "calculatedParameter"
_CAUSALITY = {PARAMETER: Fmi2Causality.parameter, INPUT: Fmi2Causality.input,
              OUTPUT: Fmi2Causality.output, CALCULATED: Fmi2Causality.calculatedParameter}
_TYPES = {float: Real, int: Integer, str: String, bool: Boolean}
_OK, _WARNING, _DISCARD, _ERROR = 0, 1, 2, 3      # FMI statuses


class AmdSlave(_PythonFmuSlave):
    """pythonfmu slave with described, unit-carrying ports and safe stepping.

    Subclasses declare ports with :meth:`port`, implement :meth:`initialize`
    (called at exit of initialisation mode, after all parameters are set) and
    :meth:`step`.
    """

    # model-description metadata shared by the amd-cosim FMUs (pythonfmu reads the class)
    author = "amd-cosim developers"
    license = "MIT"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.001)

    #: output arrays (``port(source=(attribute, j))``) that the export library may replace
    #: by views of its C output buffer, so that publishing them costs nothing: the slave
    #: then only ever writes into them in place (state restore rebinds them, the library
    #: adopts them again)
    buffer_attributes: tuple[str, ...] = ()
    #: what the step does with a refused input (the log line of :meth:`input_refused`)
    refusal_action = "its last valid value is held"
    #: all the input ports, in declaration order, if :meth:`step` reads them from
    #: ``self._input_view`` when it is not None (under the export library: a memoryview of
    #: its input buffer, ``self._input_array`` the same as a numpy view; the attributes are
    #: then refreshed only for the other entry points)
    direct_inputs: tuple[str, ...] = ()

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._step_warning = None     # set in a step: True (warning logged) or (name, value)
        self._input_view = None       # the C input buffer (direct_inputs), under the library
        self._input_array = None      # the same as a numpy view (for compiled checks)
        self._units: dict[str, str] = {}
        self._depends: dict[str, tuple[str, ...] | None] = {}
        self._failure: str | None = None
        self._host_refused = False    # a host's call refused by _refuse (read by _Bridge)
        self._getter_cache: dict = {}
        self._setter_cache: dict = {}
        self._sources: dict[str, tuple[str, int]] = {}
        self._plain_inputs: set[str] = set()     # inputs that are plain attributes
        self._attribute_outputs: set[str] = set()  # ports read as plain attributes
        self._bridge_log = None     # set by the export library's _Bridge

    # -- declaring ports --------------------------------------------------
    def port(self, name: str, causality: str, kind=float, *, unit: str | None = None,
             description: str, start, getter=None, setter=None, source=None,
             depends_on: tuple[str, ...] | None = ()):
        """Register one FMI variable.

        ``getter``/``setter`` default to an attribute of the same name.
        ``source = (attribute, index)``: an output that is ``getattr(self, attribute)[index]``
        (the export library then publishes such outputs with one vectorised copy per step).
        ``depends_on`` lists the inputs an output depends on directly
        (``()``: none; ``None``: all, the FMI default).
        """
        if kind is float and unit is None:
            raise ValueError(f"port {name}: a Real port needs a unit")
        if unit is not None and unit not in UNIT_DEFINITIONS:
            raise ValueError(f"port {name}: unit {unit!r} is not in UNIT_DEFINITIONS")
        cls = _TYPES[kind]
        c = _CAUSALITY[causality]
        if causality in (PARAMETER, CALCULATED):
            variability = Fmi2Variability.fixed
        elif kind is float:
            variability = Fmi2Variability.continuous
        else:
            variability = Fmi2Variability.discrete
        initial = None
        if causality in (OUTPUT, CALCULATED):
            initial = Fmi2Initial.approx
        if source is not None:
            attr, index = source
            getter = (lambda a=attr, j=index: getattr(self, a)[j])
            self._sources[name] = (attr, int(index))
        if getter is None:
            if not hasattr(self, name):
                setattr(self, name, start)
            getter = (lambda n=name: getattr(self, n))
            self._attribute_outputs.add(name)
        if setter is None and causality in (PARAMETER, INPUT):
            setter = (lambda v, n=name: setattr(self, n, v))
            if causality == INPUT:
                self._plain_inputs.add(name)
        var = cls(name, start=start, causality=c, variability=variability, initial=initial,
                  description=description, getter=getter, setter=setter)
        self.register_variable(var)
        if unit is not None:
            self._units[name] = unit
        if causality == OUTPUT:
            self._depends[name] = depends_on

    # -- fast access (pythonfmu checks types variable by variable on every call) --
    def _accessors(self, vrs, cls, cache, kind):
        key = (cls, tuple(vrs))
        found = cache.get(key)
        if found is None:
            found = []
            for vr in vrs:
                var = self.vars[vr]
                if not isinstance(var, cls):
                    raise TypeError(f"{var.name} (valueReference={vr}) is not of type {cls.__name__}")
                f = var.getter if kind == "get" else var.setter
                if f is None:
                    raise TypeError(f"{var.name} (valueReference={vr}) cannot be set")
                found.append(f)
            cache[key] = found
        return found

    def _refuse(self, what: str, exc: Exception, n: int):
        """A host's call with a wrong value reference or type: pythonfmu would turn the
        exception into fmi2Fatal; instead it is logged as an error and the next step is
        discarded with the same message (under amd-cosim's export library, which checks
        value references and types itself, the call also returns fmi2Error)."""
        self._failure = f"{what}: {exc}"
        self._host_refused = True
        self.log(f"{self.instance_name}: {self._failure}", Fmi2Status.error)
        return [0] * n

    def get_real(self, vrs):
        try:
            return [float(g()) for g in self._accessors(vrs, Real, self._getter_cache, "get")]
        except (TypeError, KeyError, ValueError) as exc:
            return self._refuse("fmi2GetReal", exc, len(vrs))

    def get_integer(self, vrs):
        try:
            return [int(g()) for g in self._accessors(vrs, Integer, self._getter_cache, "get")]
        except (TypeError, KeyError, ValueError) as exc:
            return self._refuse("fmi2GetInteger", exc, len(vrs))

    def set_real(self, vrs, values):
        try:
            for f, v in zip(self._accessors(vrs, Real, self._setter_cache, "set"), values):
                f(v)
        except (TypeError, KeyError, ValueError) as exc:
            self._refuse("fmi2SetReal", exc, 0)

    def set_integer(self, vrs, values):
        try:
            for f, v in zip(self._accessors(vrs, Integer, self._setter_cache, "set"), values):
                f(int(v))
        except (TypeError, KeyError, ValueError) as exc:
            self._refuse("fmi2SetInteger", exc, 0)

    def set_boolean(self, vrs, values):
        try:
            for f, v in zip(self._accessors(vrs, Boolean, self._setter_cache, "set"), values):
                f(bool(v))
        except (TypeError, KeyError, ValueError) as exc:
            self._refuse("fmi2SetBoolean", exc, 0)

    def set_string(self, vrs, values):
        try:
            for f, v in zip(self._accessors(vrs, String, self._setter_cache, "set"), values):
                f(str(v))
        except (TypeError, KeyError, ValueError) as exc:
            self._refuse("fmi2SetString", exc, 0)

    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None,
            debug=None):
        """Log through the FMI logger: at once under amd-cosim's export library, through
        pythonfmu's queue otherwise."""
        if status == Fmi2Status.warning:
            self._step_warning = True
        if self._bridge_log is None:
            return super().log(msg, status, category)
        self._bridge_log(int(status), category, msg)

    def input_refused(self, name: str, value: float) -> None:
        """Called by the input guard (``amd_guard.InputGuard.bad``) for a refused input:
        the step ends with fmi2Warning, and with a log line naming ``name`` and ``value``
        unless the step logs a warning itself."""
        if self._step_warning is None:
            self._step_warning = (name, value)

    def _step_warning_line(self, current_time: float) -> None:
        """The log line of a refused input the step did not log itself."""
        name, value = self._step_warning
        self.log(f"{self.instance_name}: t={current_time:.6g} s: input {name} = {value!r} "
                 f"refused; {self.refusal_action}", Fmi2Status.warning)

    def bind_input_buffer(self, values) -> None:
        """The export library's input buffer (a numpy view, inputs in declaration order;
        only for a slave with :attr:`direct_inputs`), or None."""
        if values is None:
            self._input_view = self._input_array = None
            return
        names = tuple(v.name for v in self.vars.values() if v.causality == Fmi2Causality.input)
        if names != tuple(self.direct_inputs):
            raise RuntimeError(f"{type(self).__name__}.direct_inputs {self.direct_inputs} "
                               f"are not its inputs {names}")
        self._input_view = memoryview(values).cast("B").cast("d")
        self._input_array = values

    # -- model description --------------------------------------------------
    def to_xml(self, model_options=dict()) -> Element:
        root = super().to_xml(model_options)
        index = {}
        for i, sv in enumerate(root.find("ModelVariables")):
            index[sv.get("name")] = i + 1
            unit = self._units.get(sv.get("name"))
            if unit is not None:
                sv.find("Real").set("unit", unit)
        # UnitDefinitions go right after CoSimulation
        used = sorted(set(self._units.values()))
        units = Element("UnitDefinitions")
        for u in used:
            unit_el = SubElement(units, "Unit", name=u)
            base = {k: str(v) for k, v in UNIT_DEFINITIONS[u].items()}
            SubElement(unit_el, "BaseUnit", base)
        children = list(root)
        pos = [c.tag for c in children].index("CoSimulation") + 1
        root.insert(pos, units)
        # ModelStructure, rebuilt
        old = root.find("ModelStructure")
        root.remove(old)
        structure = SubElement(root, "ModelStructure")
        outputs = SubElement(structure, "Outputs")
        initial_unknowns = []
        for v in self.vars.values():
            i = index[v.name]
            if v.causality == Fmi2Causality.output:
                dep = self._depends[v.name]
                attrib = {"index": str(i)}
                if dep is not None:
                    attrib["dependencies"] = " ".join(str(index[d]) for d in dep)
                    attrib["dependenciesKind"] = " ".join("dependent" for _ in dep)
                SubElement(outputs, "Unknown", attrib)
            if v.causality in (Fmi2Causality.output, Fmi2Causality.calculatedParameter):
                initial_unknowns.append(i)
        if initial_unknowns:
            iu = SubElement(structure, "InitialUnknowns")
            for i in sorted(initial_unknowns):
                SubElement(iu, "Unknown", index=str(i))
        return root

    # -- FMU state (fmi2GetFMUstate / fmi2SetFMUstate / serialisation) -----------
    #: attributes holding the model's internal state (the simulator, the filter with
    #: its covariance, the reference model, counters); subclasses list theirs
    state_attributes: tuple[str, ...] = ()

    def _get_fmu_state(self):
        ports = {v.name: v.getter() for v in self.vars.values() if v.setter is not None}
        internal = {name: getattr(self, name) for name in self.state_attributes + ("_failure",)}
        # one deepcopy, so that aliases inside the internal state stay aliases
        return copy.deepcopy({"ports": ports, "internal": internal})

    def _set_fmu_state(self, state):
        state = copy.deepcopy(state)       # the host may restore the same state again
        by_name = {v.name: v for v in self.vars.values()}
        for name, value in state["ports"].items():
            by_name[name].setter(value)
        for name, value in state["internal"].items():
            setattr(self, name, value)

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        return pickle.loads(data)

    # -- life cycle --------------------------------------------------------
    def initialize(self) -> None:  # pragma: no cover - overridden
        """Validate parameters and build the model; raise ValueError naming the parameter."""

    def step(self, current_time: float, step_size: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def enter_initialization_mode(self):
        # compute the calculated parameters and initial outputs already, so that a
        # host may read them in initialisation mode; a bad value is reported at exit
        try:
            self.initialize()
        except Exception:
            pass

    def exit_initialization_mode(self):
        try:
            self.initialize()
        except Exception as exc:  # reported, never fatal
            self._failure = f"{type(exc).__name__}: {exc}"
            self.log(f"{self.instance_name}: fmi2ExitInitializationMode: initialisation "
                     f"refused: {self._failure}", Fmi2Status.error)

    def do_step(self, current_time: float, step_size: float) -> bool:
        """pythonfmu's entry point (its library knows no fmi2Warning)."""
        return self.step_status(current_time, step_size) < _DISCARD

    def step_status(self, current_time: float, step_size: float) -> int:
        """:meth:`step` as an FMI status: 0 OK, 1 Warning (the step logged a warning or
        refused an input), 2 Discard (an exception, logged; latched unless the step was
        refused once)."""
        if self._failure is not None:   # a refused initialisation or call
            self.log(f"{self.instance_name}: cannot step at t={current_time:.6g} s: "
                     f"{self._failure}", Fmi2Status.error)
            return _DISCARD
        self._step_warning = None
        try:
            self.step(current_time, step_size)
        except Exception as exc:
            self._step_failed(current_time, exc)
            return _DISCARD
        warned = self._step_warning
        if warned is None:
            return _OK
        if warned is not True:
            self._step_warning_line(current_time)
        return _WARNING

    def _step_failed(self, current_time: float, exc: Exception) -> None:
        """Log a step's exception; latch the failure unless the step was refused once."""
        if getattr(exc, "transient", False):   # one step refused (amd_guard.InputRefused)
            self.log(f"{self.instance_name}: t={current_time:.6g} s: {exc}; step "
                     "discarded, the state is unchanged", Fmi2Status.error)
            return
        self._failure = f"{type(exc).__name__}: {exc}"
        detail = traceback.format_exc(limit=3)
        self.log(f"{self.instance_name}: do_step failed at t={current_time:.6g} s: "
                 f"{self._failure}\n{detail}", Fmi2Status.error)


# -- the Python side of amd-cosim's FMI export library (fmus/bridge/amd_fmi2.c) ---------------
_LOG_FUNCTION = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p,
                                 ctypes.c_char_p)


def _doubles(array, index=slice(None)):
    """A memoryview of ``array[index]`` as C doubles, or None if it is not a contiguous
    float64 array (numpy's slice assignment is then used)."""
    if not (isinstance(array, np.ndarray) and array.dtype == np.float64 and array.ndim == 1
            and array.flags.c_contiguous):
        return None
    part = array[index]
    return memoryview(part).cast("B").cast("d") if part.flags.c_contiguous else None


def _c_array(address: int, n: int, ctype, dtype) -> np.ndarray:
    """A numpy view of n values at a C address (memory owned by the export library)."""
    if n == 0:
        return np.zeros(0, dtype=dtype)
    return np.ctypeslib.as_array((ctype * n).from_address(address))


class _Bridge:
    """One FMU instance as the C export library sees it.

    Real inputs and outputs and Integer outputs live in C buffers (numpy views here):
    ``fmi2SetReal``/``fmi2GetReal``/``fmi2GetInteger`` on them never enter Python. Each
    entry point first copies the input buffer into the slave's input attributes and, if it
    can change the model, publishes the outputs into the output buffers before returning
    an FMI status (0 OK, 1 Warning, 2 Discard, 3 Error).

    The C side keeps the FMI state machine; it learns the variables once
    (:meth:`variables`), and a call the slave refuses comes back as fmi2Error: a refused
    initialisation from ``fmi2ExitInitializationMode``, a refused set as the setter's status,
    a refused get as None in place of the values.

    On the hot path (``do_step``) two things are skipped when the slave allows it: the
    copy of the inputs into attributes (the slave reads ``bind_input_buffer``'s array;
    the attributes are refreshed before any other entry point) and the copy of output
    arrays named in ``buffer_attributes`` (those arrays *are* the output buffer).
    """

    def __init__(self, cls, instance_name: str, resources: str, visible: bool,
                 instance: int, log_address: int):
        self._cls = cls
        self._kwargs = dict(instance_name=instance_name, resources=resources,
                            visible=bool(visible))
        self._instance = instance
        self._c_log = _LOG_FUNCTION(log_address)
        self._slave = None
        self._new_slave()
        self._bind(np.zeros(len(self._inputs) + len(self._reals)),
                   np.zeros(len(self._int_getters), dtype=np.intc))

    # -- set-up ----------------------------------------------------------------------
    def _emit(self, status: int, category, message: str) -> None:
        if self._instance is None:          # freed: the C instance is gone
            return
        self._c_log(self._instance, int(status), category.encode() if category else None,
                    str(message).encode("utf-8", "replace"))

    def _new_slave(self) -> None:
        slave = self._cls(**self._kwargs)
        slave._bridge_log = self._emit
        for m in slave.log_queue:          # messages logged while constructing
            self._emit(int(m.status), m.category, m.msg)
        slave.log_queue.clear()
        variables = list(slave.vars.values())
        inputs = [v for v in variables if isinstance(v, Real) and v.causality == Fmi2Causality.input]
        outputs = [v for v in variables if isinstance(v, Real) and v.causality == Fmi2Causality.output]
        ints = [v for v in variables if isinstance(v, Integer) and v.causality == Fmi2Causality.output]
        # outputs that are elements of one array go first, grouped by array
        grouped: dict[str, list] = {}
        others = []
        for v in outputs:
            src = slave._sources.get(v.name)
            (grouped.setdefault(src[0], []) if src else others).append(v)
        order = [v for group in grouped.values() for v in group] + others
        layout = ([v.value_reference for v in inputs], [v.value_reference for v in order],
                  [v.value_reference for v in ints])
        described = [_describe(v) for v in variables]
        if self._slave is not None and (layout, described) != (self._layout, self._variables):
            raise RuntimeError("the slave's ports changed after fmi2Reset")
        self._slave, self._layout, self._variables = slave, layout, described
        self._inputs = inputs
        self._input_names = [v.name for v in inputs]
        self._input_plain = all(v.name in slave._plain_inputs for v in inputs)
        # the slave reads its inputs from the buffer itself
        self._input_direct = bool(slave.direct_inputs) and self._input_plain
        self._reals = order
        self._groups_spec = []
        start = 0
        for attr, group in grouped.items():
            idx = np.array([slave._sources[v.name][1] for v in group], dtype=np.intp)
            if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
                idx = slice(int(idx[0]), int(idx[0]) + len(idx))     # a plain slice copy
            array = getattr(slave, attr)
            adopt = (attr in slave.buffer_attributes and idx == slice(0, len(group))
                     and isinstance(array, np.ndarray) and array.shape == (len(group),)
                     and array.dtype == np.float64)
            self._groups_spec.append((attr, idx, start, start + len(group), adopt))
            start += len(group)
        self._others = [(start + j, v.getter) for j, v in enumerate(others)]
        self._int_getters = [v.getter for v in ints]
        # Integer outputs that are plain attributes: read from the instance dict
        plain = [v.name for v in ints if v.name in slave._attribute_outputs
                 and v.name in vars(slave)]
        self._int_names = plain if len(plain) == len(ints) else None

    def _bind(self, reals: np.ndarray, ints: np.ndarray) -> None:
        n_in = len(self._inputs)
        self._buffer = reals
        self._in = reals[:n_in]
        self._out = reals[n_in:]
        self._int = ints
        self._int_view = memoryview(ints).cast("B").cast("i") if len(ints) else None
        self._groups, self._adopted = [], []
        for attr, idx, a, b, adopt in self._groups_spec:
            if adopt:
                self._adopted.append((attr, idx, self._out[a:b]))
            else:    # [attr, idx, buffer view, its memoryview, source array, its memoryview]
                self._groups.append([attr, idx, self._out[a:b], _doubles(self._out[a:b]),
                                     None, None])
        self._adopt()
        self._inputs_to_buffer()
        self._slave.bind_input_buffer(self._in if self._input_direct else None)
        self._publish()

    def _adopt(self) -> None:
        """Make the slave's ``buffer_attributes`` arrays the output buffer itself (again,
        after a state restore or reset bound them to new arrays)."""
        slave = self._slave
        for attr, _, view in self._adopted:
            array = getattr(slave, attr)
            if array is not view:
                view[:] = array
                setattr(slave, attr, view)

    def layout(self):
        return self._layout

    def variables(self):
        """Every variable as (valueReference, type code, causality, variability, initial,
        has a setter, name, what it is): the C side's checks of fmi2Get/fmi2Set calls."""
        return self._variables

    def wants_to_terminate(self) -> bool:
        """fmi2Terminated: the slave's failure is latched, every further step is discarded."""
        return self._slave._failure is not None

    def attach(self, real_address: int, n_real: int, int_address: int, n_int: int) -> None:
        """Move the values into the C buffers (called once by fmi2Instantiate)."""
        if n_real != len(self._inputs) + len(self._reals) or n_int != len(self._int_getters):
            raise RuntimeError("buffer sizes do not match the layout")
        self._bind(_c_array(real_address, n_real, ctypes.c_double, float),
                   _c_array(int_address, n_int, ctypes.c_int, np.intc))

    def detach(self) -> None:
        """Private copies again (fmi2FreeInstance frees the C buffers after this)."""
        self._bind(np.concatenate([self._in, self._out]), self._int.copy())
        self._instance = None

    # -- values between the buffers and the slave --------------------------------------
    def _buffer_to_inputs(self) -> None:
        values = self._in.tolist()
        if self._input_plain:
            self._slave.__dict__.update(zip(self._input_names, values))
        else:
            for v, x in zip(self._inputs, values):
                v.setter(x)

    def _inputs_to_buffer(self) -> None:
        for j, v in enumerate(self._inputs):
            self._in[j] = v.getter()

    def _publish(self) -> None:
        slave = self._slave
        for group in self._groups:
            attr, idx, view, view_mv, source, source_mv = group
            array = getattr(slave, attr)
            if type(idx) is not slice:
                np.take(array, idx, out=view)
                continue
            if array is not source:      # a new source array: its memoryview, if it has one
                group[4], group[5] = array, source_mv = array, _doubles(array, idx)
            if source_mv is not None:
                view_mv[:] = source_mv   # a memoryview copy: a third of numpy's cost
            else:
                view[:] = array[idx]
        out = self._out
        for j, getter in self._others:
            out[j] = getter()
        names = self._int_names
        if names is not None:
            if names:
                values, ints = slave.__dict__, self._int_view
                for j, name in enumerate(names):
                    ints[j] = values[name]
        else:
            ints = self._int
            for j, getter in enumerate(self._int_getters):
                ints[j] = getter()

    def _guarded(self, function: str, call, publish: bool = True) -> int:
        try:
            self._buffer_to_inputs()
            result = call()
            if publish:
                self._publish()
            return result
        except Exception as exc:
            self._emit(_ERROR, "logStatusError",
                       f"{self._kwargs['instance_name']}: {function}: {type(exc).__name__}: {exc}")
            return _ERROR

    # -- the FMI entry points ----------------------------------------------------------
    def do_step(self, t: float, h: float) -> int:
        # the hot path: _guarded's steps, inlined
        try:
            if self._input_direct:
                pass                    # the slave reads the input buffer itself
            elif self._input_plain:
                self._slave.__dict__.update(zip(self._input_names, self._in.tolist()))
            else:
                self._buffer_to_inputs()
            status = self._slave.step_status(t, h)
            self._publish()
            return status
        except Exception as exc:
            self._emit(_ERROR, "logStatusError",
                       f"{self._kwargs['instance_name']}: fmi2DoStep: {type(exc).__name__}: {exc}")
            return _ERROR

    def _run(self, function: str, method: str, *args, publish: bool = True) -> int:
        def call():
            getattr(self._slave, method)(*args)
            return _OK
        return self._guarded(function, call, publish)

    def setup_experiment(self, start: float, stop, tolerance) -> int:
        return self._run("fmi2SetupExperiment", "setup_experiment", start, stop, tolerance)

    def enter_initialization_mode(self) -> int:
        return self._run("fmi2EnterInitializationMode", "enter_initialization_mode")

    def exit_initialization_mode(self) -> int:
        status = self._run("fmi2ExitInitializationMode", "exit_initialization_mode")
        if status < _ERROR and self._slave._failure is not None:
            return _ERROR           # parameters refused (logged by the slave, naming them)
        return status

    def terminate(self) -> int:
        return self._run("fmi2Terminate", "terminate", publish=False)

    def reset(self) -> int:
        def renew():
            self._new_slave()
            self._bind(self._buffer, self._int)
            return _OK
        return self._guarded("fmi2Reset", renew)

    def _setter(self, function: str, method: str, vrs, values) -> int:
        def call():
            slave = self._slave
            slave._host_refused = False
            getattr(slave, method)(list(vrs), list(values))
            self._inputs_to_buffer()
            return _ERROR if slave._host_refused else _OK
        return self._guarded(function, call)

    def set_real(self, vrs, values) -> int:
        return self._setter("fmi2SetReal", "set_real", vrs, values)

    def set_integer(self, vrs, values) -> int:
        return self._setter("fmi2SetInteger", "set_integer", vrs, values)

    def set_boolean(self, vrs, values) -> int:
        return self._setter("fmi2SetBoolean", "set_boolean", vrs, values)

    def set_string(self, vrs, values) -> int:
        return self._setter("fmi2SetString", "set_string", vrs, values)

    def _getter(self, method: str, vrs):
        """The values, or None if the slave refused the call (logged)."""
        self._buffer_to_inputs()
        slave = self._slave
        slave._host_refused = False
        values = getattr(slave, method)(list(vrs))
        return None if slave._host_refused else values

    def get_real(self, vrs):
        return self._getter("get_real", vrs)

    def get_integer(self, vrs):
        return self._getter("get_integer", vrs)

    def get_boolean(self, vrs):
        return self._getter("get_boolean", vrs)

    def get_string(self, vrs):
        return self._getter("get_string", vrs)

    def get_state(self):
        self._buffer_to_inputs()
        return self._slave._get_fmu_state()

    def set_state(self, state) -> int:
        def restore():
            self._slave._set_fmu_state(state)
            self._adopt()
            self._inputs_to_buffer()
            return _OK
        return self._guarded("fmi2SetFMUstate", restore)

    def serialize(self, state) -> bytes:
        return self._slave._fmu_state_to_bytes(state)

    def deserialize(self, data: bytes):
        return self._slave._fmu_state_from_bytes(data)


#: the export library's type codes (T_REAL ... in amd_fmi2.c)
_TYPE_CODES = ((Real, 1), (Integer, 2), (Boolean, 3), (String, 4))


def _describe(v) -> tuple:
    """One variable for the export library: (valueReference, type code, causality,
    variability, initial, has a setter, name, what it is), FMI 2.0's defaults filled in
    (causality local, variability continuous, initial by the table of section 2.2.7)."""
    code = next(c for cls, c in _TYPE_CODES if isinstance(v, cls))
    causality = v.causality.name if v.causality is not None else "local"
    variability = v.variability.name if v.variability is not None else "continuous"
    if v.initial is not None:
        initial = v.initial.name
    elif causality == "parameter":
        initial = "exact"
    elif causality in ("output", "local"):
        initial = "exact" if variability == "constant" else "calculated"
    elif causality == "calculatedParameter":
        initial = "calculated"
    else:                                   # input, independent: no initial
        initial = ""
    what = {"parameter": f"{variability} parameter", "calculatedParameter": "calculated parameter",
            "local": "local variable"}.get(causality, causality)
    what = ("an " if what[0] in "aeiou" else "a ") + what
    return (int(v.value_reference), code, causality, variability, initial,
            int(v.setter is not None), v.name, what)


def _bridge_instantiate(module: str, instance_name: str, resources: str, visible: int,
                        logging_on: int, instance: int, log_address: int) -> _Bridge:
    """fmi2Instantiate's entry into Python: the slave class of ``module`` in a _Bridge."""
    mod = importlib.import_module(module)
    classes = [c for c in vars(mod).values()
               if isinstance(c, type) and issubclass(c, AmdSlave) and c.__module__ == mod.__name__]
    if len(classes) != 1:
        raise RuntimeError(f"module {module} defines {len(classes)} slave classes, expected 1")
    return _Bridge(classes[0], instance_name, resources, bool(visible), instance, log_address)


def _tree_hash(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(folder.rglob("*.py")):
        h.update(str(f.relative_to(folder)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def cache_root() -> Path:
    """Where compiled kernels survive between FMU instantiations.

    ``AMD_COSIM_CACHE`` if set, else ``$XDG_CACHE_HOME/amd-cosim`` or
    ``~/.cache/amd-cosim``.
    """
    env = os.environ.get("AMD_COSIM_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "amd-cosim"


def import_core(resources: Path, package: str):
    """Import this FMU's private copy of the physics core; returns the module.

    fmpy and other hosts unpack an FMU into a fresh temporary folder each
    time, where numba's on-disk cache would be lost. So the package is first
    copied (once per content hash) to :func:`cache_root` and imported from
    there, under a name made of that hash (``amd_core_<hash>``); numba then
    reuses its compiled kernels. FMUs whose copies are equal (the FMUs of one
    build: the plant, estimator and controllers) so share one module and one set
    of compiled kernels in a process and on disk: a kernel they all use (the
    structure's RK4) is compiled once, not once per FMU. Copies that differ (FMUs
    of different builds in one host) have different names and stay apart. If that
    folder cannot be written, the copy inside the FMU is imported under its
    private name ``package`` and the kernels are compiled afresh.
    """
    source = Path(resources) / package
    try:
        name = f"amd_core_{_tree_hash(source)}"
        if name in sys.modules:
            return sys.modules[name]
        target = cache_root() / name
        if not (target / name / "__init__.py").exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=target.parent))
            shutil.copytree(source, tmp / name)
            try:
                os.replace(tmp, target)
            except OSError:  # another process won the race
                shutil.rmtree(tmp, ignore_errors=True)
        location = target
    except OSError:
        name, location = package, Path(resources)
        if name in sys.modules:
            return sys.modules[name]
    sys.path.insert(0, str(location))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(location))
