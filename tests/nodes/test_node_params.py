"""Node parameters declared from dataclasses: specs, validation with the parameter named, live updates."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import pytest

from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.serve.params import (
    apply_updates,
    check_value,
    flatten,
    param,
    param_specs,
    params_from_values,
    unflatten,
)


@dataclass(frozen=True)
class Udp:
    host: str = param("127.0.0.1", "server address")
    port: int = param(15000, "server port", min=1, max=65535)


@dataclass(frozen=True)
class Example:
    backend: Literal["sim", "udp"] = param("sim", "which backend")
    gain: float = param(1.0, "a gain", min=0.0, max=10.0, dynamic=True)
    names: tuple[str, ...] = param(("a", "b"), "joint names")
    udp: Udp = Udp()

    def validate(self) -> None:
        if self.backend == "udp" and self.udp.host == "":
            raise ConfigError("udp.host", "required with backend udp")


def test_specs_flatten_nested_dataclasses():
    specs = {s.name: s for s in param_specs(Example)}
    assert list(specs) == ["backend", "gain", "names", "udp.host", "udp.port"]
    assert specs["backend"].type == "str" and specs["backend"].choices == ("sim", "udp")
    assert specs["gain"].type == "float" and specs["gain"].dynamic
    assert specs["names"].type == "str[]" and specs["names"].default == ["a", "b"]
    assert specs["udp.port"].type == "int" and (specs["udp.port"].min_value, specs["udp.port"].max_value) == (1, 65535)
    assert "one of 'sim', 'udp'" in specs["backend"].constraints
    assert "fixed while the node runs" in specs["udp.port"].constraints


def test_values_to_params_and_back():
    p = params_from_values(Example, {"backend": "udp", "udp.port": 16000, "use_sim_time": True})
    assert p.backend == "udp" and p.udp.port == 16000 and p.udp.host == "127.0.0.1"
    assert flatten(p) == {"backend": "udp", "gain": 1.0, "names": ["a", "b"], "udp.host": "127.0.0.1",
                          "udp.port": 16000}
    assert unflatten({"udp.port": 1, "gain": 2.0}) == {"udp": {"port": 1}, "gain": 2.0}


@pytest.mark.parametrize(
    "values, message",
    [
        ({"backend": "tcp"}, "backend: 'tcp' is not one of ['sim', 'udp']"),
        ({"udp.port": 0}, "udp.port: 0 is below the minimum 1"),
        ({"gain": float("nan")}, "gain: NaN is not a valid value"),
        ({"gain": "high"}, "gain: expected float"),
        ({"backend": "udp", "udp.host": ""}, "udp.host: required with backend udp"),
    ],
)
def test_bad_values_name_the_parameter(values, message):
    with pytest.raises(ConfigError) as err:
        params_from_values(Example, values)
    assert message.split(": ", 1)[1] in str(err.value) and message.split(":")[0] in str(err.value)


def test_live_updates_only_for_dynamic_parameters():
    p = params_from_values(Example, {})
    assert apply_updates(p, {"gain": 2.5}, running=True).gain == 2.5
    with pytest.raises(ConfigError, match="udp.port: cannot change while the node runs"):
        apply_updates(p, {"udp.port": 16001}, running=True)
    assert apply_updates(p, {"udp.port": 16001}, running=False).udp.port == 16001
    with pytest.raises(ConfigError, match="gain: 11.0 is above the maximum 10.0"):
        apply_updates(p, {"gain": 11.0}, running=True)
    # parameters the dataclass does not own (use_sim_time, qos overrides) pass through untouched
    assert apply_updates(p, {"use_sim_time": True}, running=True) == p


def test_check_value_and_declaration_errors():
    spec = {s.name: s for s in param_specs(Example)}["gain"]
    assert check_value(spec, 3.0) is None and "below" in check_value(spec, -1.0)

    @dataclass(frozen=True)
    class NoMeta:
        x: int = 3

    with pytest.raises(TypeError, match="param"):
        param_specs(NoMeta)

    @dataclass(frozen=True)
    class EmptyList:
        xs: tuple[str, ...] = param((), "nothing")

    with pytest.raises(TypeError, match="non-empty default"):
        param_specs(EmptyList)
