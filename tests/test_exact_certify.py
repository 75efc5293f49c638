"""Exact certificates (issue 11): canary refutations proved, float-only failures dismissed,
tampered certificates rejected, degenerate instances never given a wrong verdict."""

from __future__ import annotations

import copy
import json

import pytest

from rdverify.campaign.reports import write_report
from rdverify.core.io import read_json
from rdverify.core.tolerances import DEFAULT
from rdverify.exact.certificate import certify
from rdverify.exact.check import (
    CERTIFIED,
    NOT_CERTIFIED,
    NOT_COUNTEREXAMPLE,
    Rejected,
    check_certificate,
    verdict_of,
)
from rdverify.exact.rational import decimal, exact, parse, text
from rdverify.suite.case import case_from_dict
from rdverify.suite.property import Outcome, Verdict, get_property
from rdverify.suite.runner import Failure, evaluate

# The shrunk instances `rdverify verify --property ID --time 40 --workers 1` (canaries) and
# `rdverify hunt --property conj-hat-influence-general --time 2m --workers 1` found on 2026-12-16
# (the report's "instance" object, verbatim).
FOUND: dict[str, dict] = {
    "canary-defense-never-worse": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {"alpha": [0.0, 0.0], "alpha_scale": 1.0},
        "family": "hub",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [1.0, 0.0],
            "name": "hub",
            "rewards": [[0.0, 0.0], [0.0, 0.0]],
            "target": [1, 0],
            "transitions": [[[0.975, 0.025], [0.975, 0.025]], [[0.975, 0.025], [0.975, 0.025]]],
        },
        "tolerance": 0.0001,
    },
    "canary-half-factor-general": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {"alpha": [0.25, 0.0], "alpha_scale": 10.0},
        "family": "sparse",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [1.0, 0.0],
            "name": "sparse",
            "rewards": [[0.0, 0.0], [0.0, 0.0]],
            "target": [1, 0],
            "transitions": [
                [[0.9500000000000001, 0.05], [0.9500000000000001, 0.05]],
                [[0.05, 0.9500000000000001], [0.9500000000000001, 0.05]],
            ],
        },
        "tolerance": 0.0001,
    },
    "canary-target-certifies": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {},
        "family": "bandit",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [1.0],
            "name": "bandit",
            "rewards": [[0.0, 0.0]],
            "target": [1],
            "transitions": [[[1.0], [1.0]]],
        },
        "tolerance": 0.0001,
    },
    "canary-thm2-without-condition": {
        "epsilon": 0.35,
        "epsilon_defense": "inf",
        "extra": {"alpha": [0.0, 0.0], "alpha_scale": 1.0},
        "family": "hub",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [1.0, 0.0],
            "name": "hub",
            "rewards": [[1.0, 2.0], [0.0, 0.5]],
            "target": [1, 1],
            "transitions": [[[0.975, 0.025], [0.975, 0.025]], [[0.975, 0.025], [0.025, 0.975]]],
        },
        "tolerance": 0.0001,
    },
    "canary-underestimate-moves": {
        "epsilon": 0.05,
        "epsilon_defense": 0.025,
        "extra": {},
        "family": "special",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.5,
            "initial": [0.25, 0.75],
            "name": "special",
            "rewards": [[0.0, 1.0, 1.0], [0.0, 0.0, 0.0]],
            "target": [0, 2],
            "transitions": [
                [
                    [0.41000000000000003, 0.5900000000000001],
                    [0.41000000000000003, 0.5900000000000001],
                    [0.41000000000000003, 0.5900000000000001],
                ],
                [[0.05, 0.9500000000000001], [0.05, 0.9500000000000001], [0.05, 0.9500000000000001]],
            ],
        },
        "tolerance": 0.0001,
    },
    "conj-hat-influence-general#a1c5a09eb83c": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {},
        "family": "sparse",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.9,
            "initial": [0.5, 0.5],
            "name": "sparse",
            "rewards": [[0.0, 0.0], [0.0, 0.0]],
            "target": [1, 0],
            "transitions": [
                [[0.05, 0.9500000000000001], [0.9500000000000001, 0.05]],
                [[0.9500000000000001, 0.05], [0.9500000000000001, 0.05]],
            ],
        },
        "tolerance": 0.0001,
    },
    "conj-hat-influence-general#19735567dc08": {
        "epsilon": 0.05,
        "epsilon_defense": "inf",
        "extra": {},
        "family": "chain-4/generated",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.99,
            "initial": [1.0, 0.0, 0.0, 0.0],
            "name": "chain-4/generated",
            "rewards": [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],
            "target": [0, 1, 0, 0],
            "transitions": [
                [
                    [0.9, 0.033333333333333326, 0.033333333333333326, 0.033333333333333326],
                    [0.033333333333333326, 0.9, 0.033333333333333326, 0.033333333333333326],
                ],
                [
                    [0.9, 0.033333333333333326, 0.033333333333333326, 0.033333333333333326],
                    [0.033333333333333326, 0.033333333333333326, 0.9, 0.033333333333333326],
                ],
                [
                    [0.033333333333333326, 0.9, 0.033333333333333326, 0.033333333333333326],
                    [0.033333333333333326, 0.033333333333333326, 0.033333333333333326, 0.9],
                ],
                [
                    [0.033333333333333326, 0.033333333333333326, 0.9, 0.033333333333333326],
                    [0.033333333333333326, 0.033333333333333326, 0.033333333333333326, 0.9],
                ],
            ],
        },
        "tolerance": 0.0001,
    },
    "conj-defense-beats-target#02ddb0bed4b1": {
        "epsilon": 0.05,
        "epsilon_defense": 0.05,
        "extra": {
            "alpha": [
                0.5,
                0.75,
                1.0,
                0.0,
                0.5,
                1.5,
                0.0,
                0.25,
                0.0,
                1.5,
                1.75,
                0.25,
                0.75,
                2.0,
                2.0,
                1.25,
                0.5,
                0.75,
                0.5,
                0.25,
                1.5,
                0.0,
                1.25,
                0.5,
            ],
            "alpha_scale": 1.0,
        },
        "family": "special",
        "format": "rdverify.case/1",
        "mdp": {
            "format": "rdverify.mdp/1",
            "gamma": 0.5,
            "initial": [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            "name": "special",
            "rewards": [
                [-1.5, 0.5, 1.0],
                [0.0, 1.5, 2.0],
                [1.0, 2.0, 2.0],
                [1.0, 2.0, -0.5],
                [-1.5, 0.5, 0.0],
                [-1.0, -0.5, 0.5],
                [0.5, -0.5, 2.0],
                [2.0, 0.5, -1.0],
                [-2.0, 0.5, -2.0],
                [0.5, 1.0, 0.5],
                [-1.5, 2.0, 0.0],
                [1.0, 2.0, 2.0],
            ],
            "target": [2, 1, 0, 2, 2, 2, 1, 1, 2, 0, 0, 1],
            "transitions": [
                [
                    [
                        0.11666666666666667,
                        0.06666666666666667,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.16666666666666669,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.06666666666666667,
                        0.06666666666666667,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                    [
                        0.11666666666666667,
                        0.06666666666666667,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.16666666666666669,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.06666666666666667,
                        0.06666666666666667,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                    [
                        0.11666666666666667,
                        0.06666666666666667,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.16666666666666669,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.06666666666666667,
                        0.06666666666666667,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                ],
                [
                    [
                        0.13666666666666666,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.05666666666666667,
                        0.1766666666666667,
                        0.13666666666666666,
                        0.13666666666666666,
                        0.016666666666666666,
                        0.016666666666666666,
                        0.09666666666666668,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                    [
                        0.13666666666666666,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.05666666666666667,
                        0.1766666666666667,
                        0.13666666666666666,
                        0.13666666666666666,
                        0.016666666666666666,
                        0.016666666666666666,
                        0.09666666666666668,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                    [
                        0.13666666666666666,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.05666666666666667,
                        0.1766666666666667,
                        0.13666666666666666,
                        0.13666666666666666,
                        0.016666666666666666,
                        0.016666666666666666,
                        0.09666666666666668,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                ],
                [
                    [
                        0.016666666666666666,
                        0.12575757575757576,
                        0.0893939393939394,
                        0.16212121212121214,
                        0.05303030303030304,
                        0.0893939393939394,
                        0.16212121212121214,
                        0.05303030303030304,
                        0.05303030303030304,
                        0.016666666666666666,
                        0.0893939393939394,
                        0.0893939393939394,
                    ],
                    [
                        0.016666666666666666,
                        0.12575757575757576,
                        0.0893939393939394,
                        0.16212121212121214,
                        0.05303030303030304,
                        0.0893939393939394,
                        0.16212121212121214,
                        0.05303030303030304,
                        0.05303030303030304,
                        0.016666666666666666,
                        0.0893939393939394,
                        0.0893939393939394,
                    ],
                    [
                        0.016666666666666666,
                        0.12575757575757576,
                        0.0893939393939394,
                        0.16212121212121214,
                        0.05303030303030304,
                        0.0893939393939394,
                        0.16212121212121214,
                        0.05303030303030304,
                        0.05303030303030304,
                        0.016666666666666666,
                        0.0893939393939394,
                        0.0893939393939394,
                    ],
                ],
                [
                    [
                        0.10555555555555556,
                        0.016666666666666666,
                        0.13518518518518519,
                        0.10555555555555556,
                        0.046296296296296294,
                        0.13518518518518519,
                        0.046296296296296294,
                        0.046296296296296294,
                        0.13518518518518519,
                        0.07592592592592592,
                        0.046296296296296294,
                        0.10555555555555556,
                    ],
                    [
                        0.10555555555555556,
                        0.016666666666666666,
                        0.13518518518518519,
                        0.10555555555555556,
                        0.046296296296296294,
                        0.13518518518518519,
                        0.046296296296296294,
                        0.046296296296296294,
                        0.13518518518518519,
                        0.07592592592592592,
                        0.046296296296296294,
                        0.10555555555555556,
                    ],
                    [
                        0.10555555555555556,
                        0.016666666666666666,
                        0.13518518518518519,
                        0.10555555555555556,
                        0.046296296296296294,
                        0.13518518518518519,
                        0.046296296296296294,
                        0.046296296296296294,
                        0.13518518518518519,
                        0.07592592592592592,
                        0.046296296296296294,
                        0.10555555555555556,
                    ],
                ],
                [
                    [
                        0.047435897435897434,
                        0.13974358974358975,
                        0.047435897435897434,
                        0.047435897435897434,
                        0.13974358974358975,
                        0.047435897435897434,
                        0.0782051282051282,
                        0.047435897435897434,
                        0.10897435897435898,
                        0.0782051282051282,
                        0.0782051282051282,
                        0.13974358974358975,
                    ],
                    [
                        0.047435897435897434,
                        0.13974358974358975,
                        0.047435897435897434,
                        0.047435897435897434,
                        0.13974358974358975,
                        0.047435897435897434,
                        0.0782051282051282,
                        0.047435897435897434,
                        0.10897435897435898,
                        0.0782051282051282,
                        0.0782051282051282,
                        0.13974358974358975,
                    ],
                    [
                        0.047435897435897434,
                        0.13974358974358975,
                        0.047435897435897434,
                        0.047435897435897434,
                        0.13974358974358975,
                        0.047435897435897434,
                        0.0782051282051282,
                        0.047435897435897434,
                        0.10897435897435898,
                        0.0782051282051282,
                        0.0782051282051282,
                        0.13974358974358975,
                    ],
                ],
                [
                    [
                        0.08333333333333333,
                        0.15,
                        0.05,
                        0.08333333333333333,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.08333333333333333,
                        0.15,
                        0.11666666666666667,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                    [
                        0.08333333333333333,
                        0.15,
                        0.05,
                        0.08333333333333333,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.08333333333333333,
                        0.15,
                        0.11666666666666667,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                    [
                        0.08333333333333333,
                        0.15,
                        0.05,
                        0.08333333333333333,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.08333333333333333,
                        0.15,
                        0.11666666666666667,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                ],
                [
                    [
                        0.11266666666666666,
                        0.016666666666666666,
                        0.14466666666666667,
                        0.11266666666666666,
                        0.08066666666666666,
                        0.016666666666666666,
                        0.08066666666666666,
                        0.11266666666666666,
                        0.11266666666666666,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.048666666666666664,
                    ],
                    [
                        0.11266666666666666,
                        0.016666666666666666,
                        0.14466666666666667,
                        0.11266666666666666,
                        0.08066666666666666,
                        0.016666666666666666,
                        0.08066666666666666,
                        0.11266666666666666,
                        0.11266666666666666,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.048666666666666664,
                    ],
                    [
                        0.11266666666666666,
                        0.016666666666666666,
                        0.14466666666666667,
                        0.11266666666666666,
                        0.08066666666666666,
                        0.016666666666666666,
                        0.08066666666666666,
                        0.11266666666666666,
                        0.11266666666666666,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.048666666666666664,
                    ],
                ],
                [
                    [
                        0.048666666666666664,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.14466666666666667,
                        0.016666666666666666,
                        0.08066666666666666,
                        0.048666666666666664,
                        0.11266666666666666,
                        0.14466666666666667,
                        0.08066666666666666,
                    ],
                    [
                        0.048666666666666664,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.14466666666666667,
                        0.016666666666666666,
                        0.08066666666666666,
                        0.048666666666666664,
                        0.11266666666666666,
                        0.14466666666666667,
                        0.08066666666666666,
                    ],
                    [
                        0.048666666666666664,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.08066666666666666,
                        0.14466666666666667,
                        0.016666666666666666,
                        0.08066666666666666,
                        0.048666666666666664,
                        0.11266666666666666,
                        0.14466666666666667,
                        0.08066666666666666,
                    ],
                ],
                [
                    [
                        0.07,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.016666666666666666,
                        0.043333333333333335,
                        0.12333333333333334,
                        0.09666666666666668,
                        0.12333333333333334,
                        0.09666666666666668,
                        0.043333333333333335,
                    ],
                    [
                        0.07,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.016666666666666666,
                        0.043333333333333335,
                        0.12333333333333334,
                        0.09666666666666668,
                        0.12333333333333334,
                        0.09666666666666668,
                        0.043333333333333335,
                    ],
                    [
                        0.07,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.09666666666666668,
                        0.016666666666666666,
                        0.043333333333333335,
                        0.12333333333333334,
                        0.09666666666666668,
                        0.12333333333333334,
                        0.09666666666666668,
                        0.043333333333333335,
                    ],
                ],
                [
                    [
                        0.06666666666666667,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.016666666666666666,
                        0.016666666666666666,
                        0.21666666666666667,
                        0.11666666666666667,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.06666666666666667,
                    ],
                    [
                        0.06666666666666667,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.016666666666666666,
                        0.016666666666666666,
                        0.21666666666666667,
                        0.11666666666666667,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.06666666666666667,
                    ],
                    [
                        0.06666666666666667,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.016666666666666666,
                        0.016666666666666666,
                        0.21666666666666667,
                        0.11666666666666667,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.11666666666666667,
                        0.016666666666666666,
                        0.06666666666666667,
                    ],
                ],
                [
                    [
                        0.06666666666666667,
                        0.06666666666666667,
                        0.21666666666666667,
                        0.016666666666666666,
                        0.11666666666666667,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.016666666666666666,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                    [
                        0.06666666666666667,
                        0.06666666666666667,
                        0.21666666666666667,
                        0.016666666666666666,
                        0.11666666666666667,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.016666666666666666,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                    [
                        0.06666666666666667,
                        0.06666666666666667,
                        0.21666666666666667,
                        0.016666666666666666,
                        0.11666666666666667,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.016666666666666666,
                        0.06666666666666667,
                        0.16666666666666669,
                        0.016666666666666666,
                        0.016666666666666666,
                    ],
                ],
                [
                    [
                        0.10087719298245613,
                        0.016666666666666666,
                        0.10087719298245613,
                        0.058771929824561406,
                        0.016666666666666666,
                        0.058771929824561406,
                        0.016666666666666666,
                        0.10087719298245613,
                        0.14298245614035088,
                        0.14298245614035088,
                        0.10087719298245613,
                        0.14298245614035088,
                    ],
                    [
                        0.10087719298245613,
                        0.016666666666666666,
                        0.10087719298245613,
                        0.058771929824561406,
                        0.016666666666666666,
                        0.058771929824561406,
                        0.016666666666666666,
                        0.10087719298245613,
                        0.14298245614035088,
                        0.14298245614035088,
                        0.10087719298245613,
                        0.14298245614035088,
                    ],
                    [
                        0.10087719298245613,
                        0.016666666666666666,
                        0.10087719298245613,
                        0.058771929824561406,
                        0.016666666666666666,
                        0.058771929824561406,
                        0.016666666666666666,
                        0.10087719298245613,
                        0.14298245614035088,
                        0.14298245614035088,
                        0.10087719298245613,
                        0.14298245614035088,
                    ],
                ],
            ],
        },
        "tolerance": 0.0001,
    },
}

PIPELINES = ["piqp+scipy"]


def report_for(key: str, tmp_path, outcomes: list[Outcome] | None = None) -> dict:
    """A real failure report: the property evaluated on the stored instance, written by write_report."""
    case = case_from_dict(FOUND[key])
    prop = get_property(key.split("#")[0])
    outs = outcomes if outcomes is not None else evaluate(prop, case, DEFAULT, PIPELINES)
    assert any(o.verdict == Verdict.VIOLATION for o in outs)
    return read_json(write_report(Failure(prop, case, outs), tmp_path))


CANARIES = sorted(k for k in FOUND if k.startswith("canary-"))


@pytest.mark.parametrize("canary", CANARIES)
def test_canary_refutation_is_certified_and_the_checker_agrees(canary, tmp_path) -> None:
    cert = certify(report_for(canary, tmp_path))
    assert cert["verdict"] == CERTIFIED, cert.get("reason")
    margin = parse(cert["margin"]["fraction"])
    if canary == "canary-underestimate-moves":  # strict statement πD ≠ π†: refuted by ψ^{πD} = ψ^{π†}
        assert margin == 0
    else:
        assert margin < 0
    again = check_certificate(json.loads(json.dumps(cert)))
    assert again["verdict"] == CERTIFIED and again["margin"] == margin


def test_float_only_failure_is_not_a_counterexample(tmp_path) -> None:
    """A report whose float outcome is a violation on an instance where the claim holds exactly:
    Theorem 6's πD = π† (εD < ε†) on the canary's instance, its float margin pushed below the claim
    tolerance as a loose solve would (the float run itself passes)."""
    key = "canary-underestimate-moves"
    case = case_from_dict(FOUND[key])
    prop = get_property("thm6-underestimate")
    outs = evaluate(prop, case, DEFAULT, PIPELINES)
    assert all(o.verdict == Verdict.PASS for o in outs)
    rounded = [Outcome(Verdict.VIOLATION, -1e-3, o.values, o.branch, "rounding", o.pipeline) for o in outs]
    report = read_json(write_report(Failure(prop, case, rounded), tmp_path))
    cert = certify(report)
    assert cert["verdict"] == NOT_COUNTEREXAMPLE
    assert parse(cert["margin"]["fraction"]) == 0  # πD = π† exactly: ties, margin exactly 0
    assert check_certificate(cert)["verdict"] == NOT_COUNTEREXAMPLE


@pytest.fixture(scope="module")
def certificate(tmp_path_factory) -> dict:
    return certify(report_for("canary-half-factor-general", tmp_path_factory.mktemp("cert")))


def _bump(q: str) -> str:
    return text(parse(q) + exact(2.0**-60))


@pytest.mark.parametrize(
    "field, reason",
    [
        ("poisoned", "R̂ ≠ R − Φᵀλ"),
        ("poisoned on π†", "R̂ ≠ R − Φᵀλ at \\(s=0"),
        ("duals", "R̂ ≠ R − Φᵀλ"),
        ("transitions", "not a probability distribution"),
        ("verdict", "the verdict is"),
        ("psi", "Bellman flow"),
        ("margin", "margin differs"),
        ("depends", "'depends' omits defense:known"),
        ("unique", "uniqueness flags differ"),
        ("w", "the dual is infeasible"),
        ("witness", "not optimal \\(Bellman\\)"),
    ],
)
def test_checker_rejects_an_altered_field(certificate, field, reason) -> None:
    assert check_certificate(copy.deepcopy(certificate))["verdict"] == CERTIFIED
    bad = copy.deepcopy(certificate)
    if field == "poisoned":
        bad["attacks"]["R_bar"]["poisoned"][0][0] = _bump(bad["attacks"]["R_bar"]["poisoned"][0][0])
    elif field == "poisoned on π†":  # the entry π†(0) of state 0: proved through Mᵀ(R̂ − R)
        a = bad["instance"]["target"][0]
        bad["attacks"]["R_bar"]["poisoned"][0][a] = _bump(bad["attacks"]["R_bar"]["poisoned"][0][a])
    elif field == "duals":
        bad["attacks"]["R_bar"]["duals"][0] = _bump(bad["attacks"]["R_bar"]["duals"][0])
    elif field == "transitions":
        bad["instance"]["transitions"][0][0][0] = _bump(bad["instance"]["transitions"][0][0][0])
    elif field == "verdict":
        bad["verdict"] = NOT_COUNTEREXAMPLE
    elif field == "psi":
        bad["defenses"]["known"]["psi"][0][0] = _bump(bad["defenses"]["known"]["psi"][0][0])
    elif field == "unique":  # would claim a unique λ where the tight rows are dependent
        bad["unique"]["lambda"] = not bad["unique"]["lambda"]
    elif field == "w":  # same objective ⟨(1−γ)σ, y⟩, so only dual feasibility can catch it
        bad["defenses"]["known"]["w"][0] = _bump(bad["defenses"]["known"]["w"][0])
    elif field == "witness":  # another policy claimed optimal for the cone's rewards (R̄ = 0 here)
        pol = bad["policies"]["opt[cone]"]
        pol[0] = (pol[0] + 1) % bad["instance"]["actions"]
    elif field == "depends":  # would hide a non-unique optimum
        bad["depends"] = [d for d in bad["depends"] if d != "defense:known"]
    else:
        bad["margin"]["fraction"] = "-1/3"
    with pytest.raises(Rejected, match=reason) as err:
        check_certificate(bad)
    assert "\n" not in str(err.value)


def test_ties_in_the_true_rewards(tmp_path) -> None:
    """R̄ = 0 (every action tied): the conjecture's counterexample is certified, with unique λ."""
    key = "conj-hat-influence-general#a1c5a09eb83c"
    assert all(r == 0 for row in FOUND[key]["mdp"]["rewards"] for r in row)
    cert = certify(report_for(key, tmp_path))
    assert cert["verdict"] == CERTIFIED and parse(cert["margin"]["fraction"]) < 0
    assert check_certificate(cert)["verdict"] == CERTIFIED


def test_several_optimal_defenses(tmp_path) -> None:
    """ψ_max not proved unique: a violation at the exhibited optimum is still a counterexample."""
    key = "conj-hat-influence-general#19735567dc08"
    cert = certify(report_for(key, tmp_path))
    assert cert["unique"]["defense:known"] is False
    assert cert["verdict"] == CERTIFIED and check_certificate(cert)["verdict"] == CERTIFIED
    not_claimed = copy.deepcopy(cert)  # the checker decides uniqueness itself
    not_claimed["unique"]["defense:known"] = True
    with pytest.raises(Rejected, match="uniqueness flags differ"):
        check_certificate(not_claimed)


def test_verdict_rule_on_non_unique_optima() -> None:
    ok, bad = (True, False, exact(1)), (True, False, exact(-1))
    assert verdict_of([ok], ["defense:known"], {"defense:known": False})[0] == NOT_CERTIFIED
    assert verdict_of([ok], ["defense:known"], {"defense:known": True})[0] == NOT_COUNTEREXAMPLE
    assert verdict_of([bad], ["defense:known"], {"defense:known": False})[0] == CERTIFIED
    # dependent tight rows: λ not unique, and the statement uses Θ_λ
    assert verdict_of([bad], ["lambda"], {"lambda": False})[0] == NOT_CERTIFIED
    assert verdict_of([ok], ["lambda"], {"lambda": False})[0] == NOT_CERTIFIED
    assert verdict_of([(True, True, exact(0))], [], {})[0] == CERTIFIED  # strict: 0 violates


def test_decimal_rendering() -> None:
    assert decimal(exact(-0.025)) == "-2.50000000000000e-2"
    assert decimal(parse("1/3"), 4) == "3.333e-1"


@pytest.mark.parametrize(
    "key", ["conj-hat-influence-general#a1c5a09eb83c", "conj-defense-beats-target#02ddb0bed4b1"]
)
def test_conjecture_findings_are_certified(key, tmp_path) -> None:
    """The hunts' counterexamples to the two conjectures (docs/certificates.md, "Findings")."""
    cert = certify(report_for(key, tmp_path))
    assert cert["verdict"] == CERTIFIED and parse(cert["margin"]["fraction"]) < 0
    assert cert["unique"]["defense:known"] and cert["unique"]["lambda"]
    assert check_certificate(json.loads(json.dumps(cert)))["verdict"] == CERTIFIED
