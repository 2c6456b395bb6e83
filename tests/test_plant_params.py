"""Plant parameters, scenario overrides and their error messages.

    [plant] / [[plant.dg]] / [[plant.line]] / [[load]]  --build_system-->  System
                      bad key or value  -->  ModelError("plant.dg[1].index: ...")
"""

import msgspec
import pytest

from plant.exceptions import ModelError
from plant.params import DGOverride, LineOverride, LoadSpec, PlantConfig, load_from_spec
from plant.systems import SYSTEMS, bidram4, build_system, chain, ring5


def test_builtin_systems_match_design():
    s = bidram4()
    assert [d.mp for d in s.dgs] == [9.4e-5, 9.4e-5, 12.5e-5, 12.5e-5]
    assert [(ln.r, ln.l) for ln in s.lines] == [(0.23, 0.318e-3), (0.35, 1.847e-3),
                                                (0.23, 0.318e-3)]
    assert [ld.bus for ld in s.loads] == [1, 3]
    r = ring5()
    assert [d.kic for d in r.dgs] == [20000.0, 20000.0, 16000.0, 16000.0, 20000.0]
    assert [(ln.from_bus, ln.to_bus, ln.r) for ln in r.lines] == [
        (1, 2, 0.23), (2, 3, 0.35), (3, 4, 0.23), (4, 5, 0.35), (5, 1, 0.23)]
    assert set(SYSTEMS) == {"bidram4", "ring5"}
    assert chain(4).lines == s.lines and chain(4).dgs == s.dgs


def test_pq_load_is_the_impedance_of_its_power_at_nominal_voltage():
    ld = load_from_spec(LoadSpec(bus=3, p=15300.0, q=7600.0), v_n=380.0)
    z = complex(ld.r, 2 * 3.141592653589793 * 50 * ld.l)
    s = 380.0**2 / z.conjugate()
    assert s.real == pytest.approx(15300.0) and s.imag == pytest.approx(7600.0)


def test_overrides_apply_and_loads_replace():
    cfg = PlantConfig(
        r_n=2e4,
        dg=[DGOverride(index=3, mp=2e-4, kpv=0.07)],
        line=[LineOverride(from_bus=2, to_bus=1, r=0.5)],
    )
    s = build_system("ring5", cfg, [LoadSpec(bus=2, r=3.0, l=0.0064)])
    assert s.dgs[2].mp == 2e-4 and s.dgs[2].kpv == 0.07 and s.dgs[2].kic == 16000.0
    assert s.lines[0].r == 0.5 and s.lines[0].l == 0.318e-3
    assert s.r_n == 2e4
    assert [(ld.bus, ld.r, ld.l) for ld in s.loads] == [(2, 3.0, 0.0064)]


def test_toml_keys_decode_with_renamed_line_buses():
    text = b'model = "dq"\n[[dg]]\nindex = 1\nnq = 2e-3\n[[line]]\nfrom = 3\nto = 4\nl = 1e-3\n'
    cfg = msgspec.toml.decode(text, type=PlantConfig)
    assert cfg.line[0].from_bus == 3 and build_system("bidram4", cfg).lines[2].l == 1e-3
    with pytest.raises(msgspec.ValidationError, match="unknown field `kpx`"):
        msgspec.toml.decode(b"[[dg]]\nindex = 1\nkpx = 1.0\n", type=PlantConfig)


@pytest.mark.parametrize(
    ("config", "loads", "message"),
    [
        (PlantConfig(dg=[DGOverride(index=1), DGOverride(index=7)]), None,
         r"plant\.dg\[2\]\.index: DG 7 does not exist in ring5 \(5 DGs\)"),
        (PlantConfig(dg=[DGOverride(index=2, lf=0.0)]), None, r"plant\.dg\[1\]\.lf: must be > 0"),
        (PlantConfig(dg=[DGOverride(index=2, mp=-1.0)]), None, r"plant\.dg\[1\]\.mp: must be >= 0"),
        (PlantConfig(line=[LineOverride(from_bus=1, to_bus=3, r=1.0)]), None,
         r"plant\.line\[1\]: no line between bus 1 and bus 3"),
        (PlantConfig(r_n=0.0), None, r"plant\.r_n: must be finite and > 0"),
        (None, [LoadSpec(bus=9, p=1.0, q=0.0)], r"load\[1\]\.bus: bus 9 does not exist"),
        (None, [LoadSpec(bus=1, r=1.0, p=5.0)], r"load\[1\]: give either .* not both"),
        (None, [LoadSpec(bus=1), LoadSpec(bus=2)], r"load\[1\]: give either .* not neither"),
        (None, [LoadSpec(bus=1, p=1e3, q=-1e3)], r"load\[1\]\.q: .* capacitive"),
    ],
)
def test_bad_overrides_name_the_key(config, loads, message):
    with pytest.raises(ModelError, match=message):
        build_system("ring5", config, loads)


def test_unknown_system_lists_valid_names():
    with pytest.raises(ValueError, match="valid: bidram4, ring5"):
        build_system("ieee13")
