"""Parsers: raw files -> ParseResult (signal table, flag table, rejections, stats)."""
