"""seo-pki: the fleet's certificates — a CA, and one certificate per vehicle, edge server, plant or router.

    seo-pki init DIR                              # DIR/ca.pem, DIR/ca.key
    seo-pki issue DIR ego1 --role vehicle         # DIR/ego1.pem (CN = ego1), DIR/ego1.key
    seo-pki dev DIR [--roster config/fleet.yaml]  # the CA and every roster node's certificate, if missing
    seo-pki show DIR/ego1.pem                     # name, role, validity (JSON)
    seo-pki secoc DIR [--dbc config/seod.dbc]     # SecOC pair keys DIR/secoc/<sender>-<receiver>.key, if missing

Private keys are written 0600 in a 0700 directory and never overwritten; keep them out of version
control (out/ is ignored). Exit codes: 0 done, 2 a usage or PKI error (one line on stderr).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from seod_drivers.secoc_keys import provision as secoc_keys
from seod_tools import cli

from seod.pki import ROLES, PkiError, ensure, init_ca, inspect, issue
from seod.roster import DEFAULT_ROSTER, load_roster


def parser() -> argparse.ArgumentParser:
    p = cli.parser("seo-pki", __doc__.split("\n\n")[0])
    sub = cli.subparsers(p)
    p_init = sub.add_parser("init", help="create the CA in DIR")
    p_init.add_argument("dir", type=Path, help="the PKI directory")
    p_init.add_argument("--days", type=cli.positive_int, default=3650, help="validity (default 3650)")
    p_issue = sub.add_parser("issue", help="issue DIR/NAME.pem and DIR/NAME.key")
    p_issue.add_argument("dir", type=Path, help="the PKI directory (with the CA)")
    p_issue.add_argument("name", help="the node's name: certificate CN and file name")
    p_issue.add_argument("--role", choices=ROLES, required=True, help="what the node is")
    p_issue.add_argument("--days", type=cli.positive_int, default=365, help="validity (default 365)")
    p_issue.add_argument("--san", action="append", default=[], help="extra DNS name or IP (repeatable)")
    p_dev = sub.add_parser("dev", help="a development PKI for every node of the roster (idempotent)")
    p_dev.add_argument("dir", type=Path, help="the PKI directory")
    p_dev.add_argument("--roster", type=cli.existing_file, default=DEFAULT_ROSTER, help="fleet roster (YAML)")
    p_secoc = sub.add_parser("secoc", help="SecOC keys (AES-128, one per sender/receiver pair of the DBC), if missing")
    p_secoc.add_argument("dir", type=Path, help="the PKI directory (keys go to DIR/secoc/, mode 0600)")
    p_secoc.add_argument("--dbc", type=cli.existing_file, default=None, help="CAN database (default: seod.dbc)")
    p_show = sub.add_parser("show", help="print a certificate's name, role and validity as JSON")
    p_show.add_argument("certificate", type=cli.existing_file, help="a NAME.pem file")
    return p


def run_pki(args: argparse.Namespace) -> int:
    try:
        if args.command == "init":
            cert, key = init_ca(args.dir, days=args.days)
            print(f"seo-pki: CA {cert} (key {key}, mode 0600)")
        elif args.command == "issue":
            identity = issue(args.dir, args.name, role=args.role, days=args.days, sans=args.san)
            print(f"seo-pki: {args.role} {args.name}: {identity.certificate} (key {identity.private_key})")
        elif args.command == "dev":
            issued = ensure(args.dir, load_roster(args.roster).nodes())
            print(f"seo-pki: {args.dir}: issued {', '.join(issued) if issued else 'nothing (all present)'}")
        elif args.command == "secoc":
            print(f"seo-pki: {args.dir / 'secoc'}: created {', '.join(secoc_keys(args.dir, args.dbc)) or 'nothing (all present)'}")
        else:
            info = inspect(args.certificate)
            print(json.dumps({
                "name": info.name, "role": info.role, "issuer": info.issuer,
                "not_before": info.not_before.isoformat(), "not_after": info.not_after.isoformat(),
                "expired": info.expired,
            }))  # fmt: skip
    except (PkiError, OSError, ValueError) as exc:
        raise cli.UsageError(str(exc)) from None
    return 0


def main(argv: list[str] | None = None) -> int:
    return cli.run(parser(), run_pki, argv)


if __name__ == "__main__":
    raise SystemExit(main())
