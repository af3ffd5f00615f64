"""Output for people: the headless ray-caster and video writer, and the browser viewer (server + web page)."""
