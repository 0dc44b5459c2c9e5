"""Energy estimate of a spiking forward pass (the convention of the SNN tracking family, 45 nm).

    E = E_MAC * MACs_stem + E_AC * sum_l T * D * r_l * MACs_l

r_l is the normalized (0..1) firing rate of the neuron feeding synaptic layer l, so T * D * r_l is the
average number of binary spikes per input element and each spike costs one accumulate per MAC of the
dense layer. The stem sees real pixels and is charged as multiply-accumulates (its input is static
over timesteps, so it is computed and charged once). The dense ANN-equivalent figure charges every
MAC of the same network at E_MAC.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sbmvtrack.energy.accounting import LayerCost
from sbmvtrack.foundation.config.schema import Config, EnergyConfig

PJ_TO_MJ = 1e-9
_PAPER = EnergyConfig()  # the paper's 45 nm constants (E_MAC, E_AC in pJ): defined once, in the config
FORMULA = "E = E_MAC * MACs_stem + E_AC * sum_l T * D * r_l * MACs_l"


@dataclass
class LayerEnergy:
    name: str
    fed_by: str | None
    macs: int
    firing_rate: float | None  # normalized 0..1; None for the MAC-charged stem
    energy_mj: float


@dataclass
class EnergyEstimate:
    energy_mj: float
    mac_energy_mj: float
    ac_energy_mj: float
    dense_ann_mj: float
    macs_total: int
    e_mac_pj: float
    e_ac_pj: float
    levels: int
    timesteps: int
    layers: list[LayerEnergy] = field(default_factory=list)

    @property
    def formula(self) -> str:
        return FORMULA


def estimate_energy(table: list[LayerCost], rates: dict[str, float], e_mac_pj: float = _PAPER.e_mac_pj,
                    e_ac_pj: float = _PAPER.e_ac_pj, levels: int = 4, timesteps: int = 1) -> EnergyEstimate:
    """Energy per frame from the layer table and per-neuron normalized firing rates."""
    layers, mac_mj, ac_mj = [], 0.0, 0.0
    for row in table:
        if row.fed_by is None:
            e = e_mac_pj * row.macs * PJ_TO_MJ
            mac_mj += e
            layers.append(LayerEnergy(row.name, None, row.macs, None, e))
            continue
        if row.fed_by not in rates:
            raise KeyError(f"no firing rate for neuron '{row.fed_by}' (feeds '{row.name}')")
        r = float(rates[row.fed_by])
        e = e_ac_pj * timesteps * levels * r * row.macs * PJ_TO_MJ
        ac_mj += e
        layers.append(LayerEnergy(row.name, row.fed_by, row.macs, r, e))
    macs = sum(row.macs for row in table)
    return EnergyEstimate(mac_mj + ac_mj, mac_mj, ac_mj, e_mac_pj * macs * PJ_TO_MJ, macs, e_mac_pj, e_ac_pj,
                          levels, timesteps, layers)


def estimate_for_config(table: list[LayerCost], rates: dict[str, float], cfg: Config) -> EnergyEstimate:
    """:func:`estimate_energy` with ``cfg``'s energy constants, neuron levels and timesteps."""
    return estimate_energy(table, rates, cfg.energy.e_mac_pj, cfg.energy.e_ac_pj, cfg.model.neuron_levels,
                           cfg.model.timesteps)


def average_firing_rate(rates: dict[str, float]) -> float:
    """Avg. SFR: the plain mean of the per-neuron normalized rates (the paper's 0..1 scale)."""
    return sum(rates.values()) / len(rates) if rates else 0.0
