"""Tokens and control leases of the ground server (gcs/auth.py)."""

from __future__ import annotations

import json
import os
import stat

import pytest

from gcs.auth import OPERATOR, TOKEN_RE, VIEWER, ControlLeases, TokenFileError, load_tokens


def test_tokens_generated_once_with_0600_and_roles(tmp_path, monkeypatch):
    monkeypatch.delenv("XWING_TOKEN", raising=False)
    monkeypatch.delenv("XWING_VIEWER_TOKEN", raising=False)
    t = load_tokens(tmp_path)
    path = tmp_path / "tokens.json"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert len(t.operator) >= 24 and t.operator != t.viewer
    assert load_tokens(tmp_path) == t  # stable across restarts
    assert t.role(t.operator) == OPERATOR and t.role(t.viewer) == VIEWER
    assert t.role(None) is None and t.role("") is None and t.role(t.operator[:-1]) is None
    os.chmod(path, 0o644)
    with pytest.raises(TokenFileError, match="chmod 600"):
        load_tokens(tmp_path)


def test_tokens_from_the_environment_win(tmp_path, monkeypatch):
    monkeypatch.setenv("XWING_TOKEN", "o" * 20)
    monkeypatch.setenv("XWING_VIEWER_TOKEN", "v" * 20)
    t = load_tokens(tmp_path)
    assert t.operator == "o" * 20 and t.viewer == "v" * 20
    assert not (tmp_path / "tokens.json").exists()  # nothing written when the environment gives both
    monkeypatch.setenv("XWING_TOKEN", "short")
    with pytest.raises(TokenFileError, match="at least 16"):
        load_tokens(tmp_path)
    monkeypatch.setenv("XWING_TOKEN", "v" * 20)
    with pytest.raises(TokenFileError, match="must differ"):
        load_tokens(tmp_path)


def test_bad_token_file_is_refused(tmp_path, monkeypatch):
    monkeypatch.delenv("XWING_TOKEN", raising=False)
    monkeypatch.delenv("XWING_VIEWER_TOKEN", raising=False)
    path = tmp_path / "tokens.json"
    path.write_text("{not json")
    os.chmod(path, 0o600)
    with pytest.raises(TokenFileError, match="not valid JSON"):
        load_tokens(tmp_path)
    path.write_text(json.dumps({"operator": "a" * 20}))  # half a file: the missing token is generated
    t = load_tokens(tmp_path)
    assert t.operator == "a" * 20 and len(t.viewer) >= 24


def test_one_console_holds_a_vehicle_until_release_or_takeover():
    leases = ControlLeases()
    assert leases.acquire("x1", "a") is None
    assert leases.acquire("x1", "a") is None  # the holder again
    assert leases.acquire("x1", "b").console == "a"
    assert leases.acquire("x2", "b") is None  # another vehicle is free
    assert leases.release("x1", "b") is False and leases.holder("x1").console == "a"
    assert leases.acquire("x1", "b", takeover=True) is None and leases.holder("x1").console == "b"
    assert leases.release("x1", "b") is True and leases.holder("x1") is None


@pytest.mark.parametrize("bad", ["has space in it..", "comma,separated,token", "semi;colon;token!",
                                 "ünïcödé-token-0000", "a" * 15, "slash/in/the/token/1", "quote\"in\"token\"1234"])
def test_tokens_must_be_subprotocol_safe(tmp_path, monkeypatch, bad):
    """A browser's WebSocket carries the token as the subprotocol xwing-token.TOKEN: only A-Z a-z 0-9 . _ ~ -."""
    monkeypatch.setenv("XWING_TOKEN", bad)
    monkeypatch.setenv("XWING_VIEWER_TOKEN", "v" * 20)
    with pytest.raises(TokenFileError, match=r"XWING_TOKEN.*at least 16 characters of A-Z a-z 0-9 \. _ ~ -") as err:
        load_tokens(tmp_path)
    assert bad not in str(err.value)  # never echoed
    monkeypatch.delenv("XWING_TOKEN")
    monkeypatch.delenv("XWING_VIEWER_TOKEN")
    path = tmp_path / "tokens.json"
    path.write_text(json.dumps({"operator": bad, "viewer": "v" * 20}))
    os.chmod(path, 0o600)
    with pytest.raises(TokenFileError, match="tokens.json"):
        load_tokens(tmp_path)


def test_generated_and_dotted_tokens_pass(tmp_path, monkeypatch):
    monkeypatch.setenv("XWING_TOKEN", "Op.Tok_en~with-every-allowed-1")
    monkeypatch.setenv("XWING_VIEWER_TOKEN", "v" * 16)
    assert load_tokens(tmp_path).operator == "Op.Tok_en~with-every-allowed-1"
    monkeypatch.delenv("XWING_TOKEN")
    monkeypatch.delenv("XWING_VIEWER_TOKEN")
    t = load_tokens(tmp_path / "fresh")  # token_urlsafe: A-Z a-z 0-9 _ -
    assert TOKEN_RE.fullmatch(t.operator) and TOKEN_RE.fullmatch(t.viewer)
