from fincoop_net.cli import app

app(prog_name="fincoop")
