"""One record of the motor constants: core.handlebar.MotorConstants; RIG.toml and the plant
derive theirs from it (the figures of eq. 7 are computed in one place)."""

from __future__ import annotations

import pytest

from backend.rigfile import default_rig_constants
from core import identification as ident
from core.handlebar import MotorConstants


def test_rig_file_plant_and_identification_share_one_record():
    rig = default_rig_constants()
    motor = rig.motor
    assert isinstance(motor, MotorConstants)
    assert ident.MotorConstants is MotorConstants  # the identification's name for it
    plant = rig.plant(inertia_kg_m2=0.0415, viscous_nm_s_per_rad=13.956, coulomb_nm=1.734)
    assert plant.motor == motor == MotorConstants.of(plant)
    assert plant == motor.plant([0.0415, 13.956, 1.734])
    # eq. (7): the plant's derived figures are the record's
    assert plant.back_emf_damping == motor.back_emf_damping
    assert (
        plant.torque_per_volt
        == motor.torque_per_volt
        == pytest.approx(motor.N_1 * motor.k_t / motor.R)
    )
    assert plant.beta_eq_prime == pytest.approx(13.956)
    assert plant.beta_eq == pytest.approx(13.956 - motor.N_1**2 * motor.k_t * motor.k_e / motor.R)


def test_a_bad_constant_is_refused_by_the_record():
    with pytest.raises(ValueError, match=r"MotorConstants\.R must be positive"):
        MotorConstants(R=0.0, L=1e-3, k_t=0.1, k_e=0.1, N_1=5.0)
