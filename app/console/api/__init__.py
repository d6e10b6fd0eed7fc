"""The console's HTTP interface: one router per domain, all thin over `app.console.Console`."""
