"""``vobench train``: the pretrained encoder is found and recorded, --epochs covers both MC-Fusion
stages, an empty validation split is an error unless asked for."""

from __future__ import annotations

import json

from vobench.cli import build_parser, main
from vobench.cli.train import DEFAULT_ENCODER, _overrides


def _args(*argv):
    return build_parser("train").parse_args(["train", *argv])


def test_epochs_cover_both_mcfusion_stages():
    assert _overrides(_args("--method", "mcfusion", "--data", "d", "--epochs", "3")) == {"epochs": 3,
                                                                                        "epochs_fusion": 3}
    assert _overrides(_args("--method", "mcfusion", "--data", "d", "--epochs", "3", "--epochs-fusion", "5")) == \
        {"epochs": 3, "epochs_fusion": 5}
    assert _overrides(_args("--method", "deepvo", "--data", "d", "--epochs", "2")) == {"epochs": 2}


def test_epochs_fusion_refused_for_single_stage_methods(capsys):
    assert main(["train", "--method", "deepvo", "--data", "d", "--epochs-fusion", "2"]) == 2
    assert "--epochs-fusion is for mcfusion's stage 2 only" in capsys.readouterr().err


def test_empty_validation_split_is_an_error(capsys, tmp_path):
    from vobench.synth import generate

    data = generate(tmp_path / "two_routes", routes=2, frames=6, size=(32, 96), progress=False)  # no val route
    assert main(["train", "--method", "deepvo", "--data", str(data)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "split 'val' holds no sequence" in err and "too small" in err and "--val-split ''" in err


def test_uses_the_pretrained_encoder_and_records_it(capsys, tiny_benchmark, tmp_path, monkeypatch):
    """With runs/encoder/encoder.pt present (as the benchmark leaves it), training starts from it,
    says so in one line, and the run's config records it; --no-encoder opts out."""
    config, _ = tiny_benchmark
    encoder = config.runs / "encoder" / "encoder.pt"
    assert encoder.is_file()
    monkeypatch.chdir(tmp_path)
    (tmp_path / DEFAULT_ENCODER).parent.mkdir(parents=True)
    (tmp_path / DEFAULT_ENCODER).symlink_to(encoder)
    argv = ["train", "--method", "deepvo", "--data", str(config.data), "--val-split", "", "--max-steps", "1",
            "--set", "image_size=[32, 96]", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "with")]) == 0
    err = capsys.readouterr().err
    assert f"deepvo starts from the flow-pretrained encoder {DEFAULT_ENCODER}" in err
    assert "no validation split" in err and "best.pt is the last epoch" in err
    record = json.loads((tmp_path / "with" / "run.json").read_text())
    assert record["config"]["flownet_weights"] == str(DEFAULT_ENCODER) and record["val_sequences"] == []
    assert main([*argv, "--out", str(tmp_path / "without"), "--no-encoder"]) == 0
    assert "random encoder (--no-encoder)" in capsys.readouterr().err
    assert json.loads((tmp_path / "without" / "run.json").read_text())["config"]["flownet_weights"] is None


def test_missing_encoder_file_named(capsys, tiny_benchmark, tmp_path):
    config, _ = tiny_benchmark
    missing = tmp_path / "nope.pt"
    assert main(["train", "--method", "deepvo", "--data", str(config.data), "--val-split", "",
                 "--encoder", str(missing)]) == 2
    err = capsys.readouterr().err
    assert f"--encoder {missing}: no such file" in err and "vobench pretrain" in err
